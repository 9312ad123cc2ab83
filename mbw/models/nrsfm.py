"""The multi-view NRSfM shape prior as a LightningModule (:class:`NRSfMPrior`).

Pipeline per frame (B frames, V views, P joints):

1. each view's 2D (P, 2), pixels with NaN where missing, is centred and scaled
   (:func:`~mbw.models.nrsfm_layers.normalize_2d`);
2. a block-sparse coding encoder (shared over views) maps it to 3x2 blocks
   (:class:`~mbw.models.nrsfm_layers.BlockSparseEncoder`), factorised into an unrotated code
   and a camera part (:func:`~mbw.models.nrsfm_layers.factorize_code`); with the default
   ``code_head='gram'`` the code is read by a small MLP from the Gram matrix of the blocks
   instead of being their leading factor (the Gram matrix is equally invariant to the camera
   and keeps the information the rank-one factor drops; on the real benchmark sets it fits and
   ranks outliers better);
3. the codes of the views that are present are averaged (a missing view has weight 0);
4. a decoder gives one canonical 3D shape (P, 3) per frame;
5. a weak-perspective OnP solve (with IRLS re-weighting of the joints) gives each view's camera
   and the reprojection, which is mapped back to pixels.

The training loss is a robust (Geman-McClure, Huber or L2) per-joint reprojection error in
normalised units, over present joints only, weighted per sample (trusted labels 1, optional
self-supervised candidates lower). Training-time augmentation: dropout of whole views from the
pooling and of single joints from the encoder input (the loss still sees every present joint,
which teaches completion), and small 2D jitter. In-plane rotation needs no augmentation: the
encoder is exactly equivariant to camera roll (see :mod:`mbw.models.nrsfm_layers`).

Inference (:meth:`NRSfMPrior.infer`) adds robust view pooling (views whose reprojection is poor
lose weight in the pooled code, a few rounds).

The settings are declared once: :class:`PriorModelConfig` (the network) and
:class:`PriorTrainingConfig` (loss, augmentation, optimiser, and the data settings the training
loop reads), the ``model`` and ``training`` parts of :class:`~mbw.prior.config.PriorConfig`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Literal

import lightning as L
import torch
from lightning.pytorch.utilities.types import OptimizerLRSchedulerConfig
from torch import Tensor

from mbw.boxes import box_diagonal
from mbw.errors import ConfigError
from mbw.models.nrsfm_layers import (
    BlockSparseEncoder,
    ShapeDecoder,
    denormalize_2d,
    factorize_code,
    normalize_2d,
    pool_views,
    robust_onp,
    robust_weights,
)

__all__ = ["NRSfMOutput", "NRSfMPrior", "PriorModelConfig", "PriorTrainingConfig", "RobustLoss", "robust_loss"]


#: robust losses of :class:`NRSfMPrior`
RobustLoss = Literal["gm", "huber", "l2"]


@dataclass
class PriorModelConfig:
    """The network of :class:`NRSfMPrior`.

    Attributes:
        dims: encoder/decoder dictionary sizes before the bottleneck.
        bottleneck: size of the pooled shape code.
        code_head: how the unrotated code is read from the bottleneck blocks: 'factor' (the
            leading factor of their rank-one factorisation) or 'gram' (a small MLP on the k x k
            Gram matrix of the blocks, which is invariant to the camera side of every block and
            keeps what the leading factor drops).
        onp_iters: IRLS rounds of the weak-perspective camera solve at inference (training uses
            the plain weighted solve; the robust loss already discounts bad joints).
        view_iters: robust view re-weighting rounds at inference.

    The network has no test-time refinement, linear (rank-3K) decoder, low-rank initialisation or
    shape normalisation: none of them beats it on both the 3D and the outlier ranking
    (docs/benchmarks.md, "Candidates").
    """

    dims: tuple[int, ...] = (256, 128, 64)
    bottleneck: int = 16
    code_head: Literal["factor", "gram"] = "gram"
    onp_iters: int = 2
    view_iters: int = 2


@dataclass
class PriorTrainingConfig:
    """How the prior is trained on the labels (and, robustly, on the candidates).

    Attributes:
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay.
        max_steps: hard cap on optimiser steps (also the length of the learning-rate decay).
        max_epochs: cap on epochs (an epoch is ``steps_per_epoch`` batches).
        steps_per_epoch: batches between validations.
        batch_size: frames per batch.
        patience: validations without improvement before early stopping.
        val_fraction: share of trusted frames held out for early stopping and calibration.
        min_trusted_frames: fewest trusted frames accepted by :meth:`mbw.prior.ShapePriorFilter.fit`.
        candidate_weight: loss weight of self-supervised candidate samples (0: trusted only).
        trusted_share: share of each batch drawn from trusted frames when candidates are used.
        loss: robust loss of candidate samples, 'gm' (Geman-McClure), 'huber' or 'l2'.
        trusted_loss: loss of trusted samples.
        anneal_steps: steps over which the candidates' robust scale falls linearly from 5x
            ``loss_scale`` to ``loss_scale`` (a saturated loss gives no gradient early on).
        loss_scale: robust loss scale in normalised units (RMS joint radius = 1).
        joint_dropout: training dropout of single joints from the encoder input.
        view_dropout: training dropout of whole views from the code pooling.
        noise: training jitter of the encoder input (normalised units).
        restarts: trainings from different initialisations, on the same held-out frames; the one
            with the lowest validation error is kept (:class:`mbw.prior.ShapePriorFilter`). One
            training in a few ends in a poor local minimum, with several times the others'
            validation error, a calibrated threshold that accepts wrong joints and a 3D two to
            three times worse (docs/benchmarks.md, "Restarts").
        restart_steps: with several ``restarts``, decide early: every restart trains to its
            first validation at or after this step, only the one with the lowest validation
            error so far trains on to the end (its run the same as if it had trained alone).
            None (or at least ``max_steps``): every restart trains to the end. A failed training
            shows early (from step 100 on, at least 2.9 times every good training's error on the
            runs measured), so 200 keeps what the restarts are for; ``mbw lift`` decides at 200
            (:data:`mbw.lifting.LIFT_RESTART_STEPS`), 40% off its CPU with the same result. The
            loop keeps None: with 200 the demo's seed 1 ended 0.018 lower, for about 4% of its
            time (docs/benchmarks.md, "Restarts decided early, in the loop").

    Training has no distillation from a low-rank NRSfM: it gives a worse 3D (docs/benchmarks.md,
    "Candidates").
    """

    lr: float = 2e-3
    weight_decay: float = 1e-4
    max_steps: int = 4000
    max_epochs: int = 1000
    steps_per_epoch: int = 25
    batch_size: int = 64
    patience: int = 80
    val_fraction: float = 0.25
    min_trusted_frames: int = 3
    candidate_weight: float = 1.0
    trusted_share: float = 0.2
    loss: RobustLoss = "gm"
    trusted_loss: RobustLoss = "huber"
    anneal_steps: int = 600
    loss_scale: float = 0.1
    joint_dropout: float = 0.1
    view_dropout: float = 0.3
    noise: float = 0.005
    restarts: int = 2
    restart_steps: int | None = None

    def __post_init__(self) -> None:
        if self.restart_steps is not None and self.restart_steps < 1:
            raise ConfigError(f"training.restart_steps must be at least 1 or None, got {self.restart_steps}")


@dataclass
class NRSfMOutput:
    """Outputs of the prior for B frames, V views, P joints, code size K."""

    S: Tensor  # (B, P, 3) canonical 3D (normalised units, up to similarity)
    code: Tensor  # (B, K) pooled code
    view_code: Tensor  # (B, V, K) per-view codes
    R: Tensor  # (B, V, 2, 3) camera rows (orthonormal)
    s: Tensor  # (B, V) camera scale (pixels per canonical unit)
    t: Tensor  # (B, V, 2) camera offset (pixels)
    W_hat: Tensor  # (B, V, P, 2) reprojection, pixels
    w_hat: Tensor  # (B, V, P, 2) reprojection, normalised units of each sample
    residual: Tensor  # (B, V, P) reprojection error, pixels (NaN where missing)
    view_weight: Tensor  # (B, V) final pooling weight of each view


def robust_loss(err: Tensor, kind: str, c: float) -> Tensor:
    """Per-joint robust penalty of residual norms ``err`` (...): Geman-McClure
    ``c^2 e^2 / (c^2 + e^2)``, Huber, or ``e^2`` (``kind`` = 'gm', 'huber', 'l2')."""
    if kind == "l2":
        return err * err
    if kind == "huber":
        return torch.where(err <= c, err * err, 2 * c * err - c * c)
    if kind == "gm":
        c2 = c * c
        return c2 * err * err / (c2 + err * err)
    raise ValueError(f"unknown loss {kind!r} (use 'gm', 'huber' or 'l2')")


class NRSfMPrior(L.LightningModule):
    """Multi-view NRSfM shape prior trained from 2D reprojection only.

    Args:
        num_joints: P.
        model: the network (:class:`PriorModelConfig`; default: its defaults).
        training: the loss, its annealing, the augmentation and the optimiser
            (:class:`PriorTrainingConfig`; the learning rate decays over ``max_steps``).

    The settings are declared once, in these two dataclasses (the ``model`` and ``training``
    parts of :class:`~mbw.prior.config.PriorConfig`); the module reads them as
    :attr:`model_config` and :attr:`training_config`.
    """

    def __init__(self, num_joints: int, model: PriorModelConfig | None = None,
                 training: PriorTrainingConfig | None = None) -> None:
        super().__init__()
        self.num_joints = int(num_joints)
        self.model_config = copy.deepcopy(model) if model is not None else PriorModelConfig()
        self.training_config = copy.deepcopy(training) if training is not None else PriorTrainingConfig()
        m = self.model_config
        dims, bottleneck, code_head = list(m.dims), m.bottleneck, m.code_head
        all_dims = [*dims, bottleneck]
        if code_head not in ("factor", "gram"):
            raise ValueError(f"unknown code_head {code_head!r} (use 'factor' or 'gram')")
        self.encoder = BlockSparseEncoder(num_joints, all_dims if code_head == "factor" else dims)
        k = int(dims[-1])
        self.gram_head = (
            torch.nn.Sequential(
                torch.nn.Linear(k * k, 4 * bottleneck),
                torch.nn.ReLU(),
                torch.nn.Linear(4 * bottleneck, bottleneck),
            )
            if code_head == "gram"
            else None
        )
        self.decoder = ShapeDecoder(num_joints, all_dims)
        #: optimiser steps taken so far (set by the training loop; the candidates' loss scale anneals with it)
        self.steps_done = 0

    # ------------------------------------------------------------------ core
    def encode(self, w: Tensor, mask: Tensor) -> Tensor:
        """w (B, V, P, 2) normalised, mask (B, V, P) -> codes (B, V, K).

        The 'gram' head reads the code from the blocks' Gram matrix and never needs the
        rotation factorisation (its power iterations cost about a quarter of a training step)."""
        B, V, P, _ = w.shape
        if self.gram_head is not None:
            M = self.encoder.blocks(w.reshape(B * V, P, 2), mask.reshape(B * V, P))  # (BV, 6, k)
            code = self.gram_head((M.transpose(1, 2) @ M).reshape(B * V, -1))  # (BV, K)
        else:
            code, _ = factorize_code(self.encoder(w.reshape(B * V, P, 2), mask.reshape(B * V, P)))
        return code.reshape(B, V, -1)

    def _cameras(
        self, S: Tensor, w: Tensor, mask: Tensor, iters: int | None = None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """S (B, P, 3), w (B, V, P, 2), mask (B, V, P) -> R (B,V,2,3), s (B,V), t (B,V,2), w_hat."""
        B, V, P, _ = w.shape
        Sv = S.unsqueeze(1).expand(B, V, P, 3).reshape(B * V, P, 3)
        R, s, t, w_hat = robust_onp(
            Sv,
            w.reshape(B * V, P, 2),
            mask.reshape(B * V, P).to(w.dtype),
            iters=self.model_config.onp_iters if iters is None else iters,
            c=self.training_config.loss_scale,
            kind="gm",
        )
        return R.reshape(B, V, 2, 3), s.reshape(B, V), t.reshape(B, V, 2), w_hat.reshape(B, V, P, 2)

    def _output(
        self,
        S: Tensor,
        code: Tensor,
        view_code: Tensor,
        w: Tensor,
        mask: Tensor,
        centre: Tensor,
        scale: Tensor,
        W: Tensor,
        view_weight: Tensor,
        onp_iters: int | None = None,
    ) -> NRSfMOutput:
        R, s, t, w_hat = self._cameras(S, w, mask, onp_iters)
        W_hat = denormalize_2d(w_hat, centre, scale)
        res = (W_hat - torch.where(mask.unsqueeze(-1), W, W_hat)).norm(dim=-1)
        res = torch.where(mask, res, torch.full_like(res, float("nan")))
        return NRSfMOutput(
            S=S,
            code=code,
            view_code=view_code,
            R=R,
            s=s * scale,
            t=t * scale.unsqueeze(-1) + centre,
            W_hat=W_hat,
            w_hat=w_hat,
            residual=res,
            view_weight=view_weight,
        )

    def forward(self, W: Tensor, view_weight: Tensor | None = None) -> NRSfMOutput:
        """One pass: W (B, V, P, 2) pixels (NaN where missing) -> :class:`NRSfMOutput`."""
        mask = torch.isfinite(W).all(-1)  # (B, V, P)
        w, centre, scale = normalize_2d(W, mask)
        view_code = self.encode(w, mask)
        present = mask.any(-1).to(W.dtype)  # (B, V)
        vw = present if view_weight is None else view_weight * present
        code = pool_views(view_code, vw)
        S = self.decoder(code)
        return self._output(S, code, view_code, w, mask, centre, scale, W, vw)

    @torch.no_grad()
    def infer(self, W: Tensor) -> NRSfMOutput:
        """Robust inference: W (B, V, P, 2) pixels -> :class:`NRSfMOutput`.

        Runs :meth:`forward`, then ``view_iters`` rounds where each view's pooling weight is
        the Geman-McClure weight of its median normalised residual (so a grossly wrong view
        stops pulling the shared code).
        """
        mask = torch.isfinite(W).all(-1)
        w, centre, scale = normalize_2d(W, mask)
        view_code = self.encode(w, mask)
        present = mask.any(-1).to(W.dtype)
        vw = present
        c = self.training_config.loss_scale
        code = pool_views(view_code, vw)
        for _ in range(self.model_config.view_iters):
            S = self.decoder(code)
            _, _, _, w_hat = self._cameras(S, w, mask)
            err = (w_hat - w).norm(dim=-1)  # (B, V, P) normalised
            err = torch.where(mask, err, torch.full_like(err, float("nan")))
            med = torch.nanmedian(err, dim=-1).values.nan_to_num(0.0)  # (B, V)
            vw = present * robust_weights(med, 2 * c, "gm").clamp_min(1e-3)
            code = pool_views(view_code, vw)
        S = self.decoder(code)
        return self._output(S, code, view_code, w, mask, centre, scale, W, vw)

    # ------------------------------------------------------------------ training
    def _loss(self, w_hat: Tensor, w: Tensor, mask: Tensor, weight: Tensor, trusted: Tensor) -> Tensor:
        """Per-joint reprojection loss in normalised units, weighted per sample: the
        ``trusted_loss`` on trusted samples, the (annealed) robust ``loss`` on the others.

        w_hat (B, V, P, 2) the reprojection and w (B, V, P, 2) the 2D, both normalised; mask
        (B, V, P) the present joints; weight (B, V) and trusted (B, V) per sample."""
        hp = self.training_config
        err = (w_hat - w).norm(dim=-1)  # (B, V, P)
        m = mask.to(w.dtype) * weight.unsqueeze(-1)
        frac = min(1.0, self.steps_done / max(1, hp.anneal_steps))
        c_cand = hp.loss_scale * (5.0 - 4.0 * frac)
        rho = torch.where(
            trusted.unsqueeze(-1),
            robust_loss(err, hp.trusted_loss, hp.loss_scale),
            robust_loss(err, hp.loss, c_cand),
        )
        return (rho * m).sum() / m.sum().clamp_min(1e-6)

    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        W, weight, trusted = batch["W"], batch["weight"], batch["trusted"]  # (B,V,P,2), (B,V), (B,V)
        hp = self.training_config
        mask = torch.isfinite(W).all(-1)  # (B, V, P)
        w, _, _ = normalize_2d(W, mask)
        # encoder input: joint dropout + jitter; loss and OnP use every present joint
        keep = mask & (torch.rand_like(w[..., 0]) >= hp.joint_dropout)
        keep = torch.where(keep.any(-1, keepdim=True), keep, mask)
        w_in = (w + hp.noise * torch.randn_like(w)) * keep.unsqueeze(-1)
        view_code = self.encode(w_in, keep)
        present = mask.any(-1)
        vkeep = present & (torch.rand_like(weight) >= hp.view_dropout)
        vkeep = torch.where(vkeep.any(-1, keepdim=True), vkeep, present)
        code = pool_views(view_code, vkeep.to(W.dtype))
        S = self.decoder(code)
        # the loss needs only the normalised reprojection: no pixels, residuals or camera outputs
        _, _, _, w_hat = self._cameras(S, w, mask, iters=0)
        return self._loss(w_hat, w, mask, weight, trusted)

    def validation_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        """The mean reprojection error of a batch's present joints, as a fraction of each sample's
        box diagonal (the early-stopping and model-selection metric)."""
        W = batch["W"]
        out = self.infer(W)
        diag = box_diagonal(out.W_hat)  # (B, V)
        frac = out.residual / diag.unsqueeze(-1)
        err = torch.nanmean(frac)
        return err

    def optimizer_and_schedule(self) -> tuple[torch.optim.AdamW, torch.optim.lr_scheduler.CosineAnnealingLR]:
        """The optimiser and its learning-rate schedule, stepped once per optimiser step (the plain
        training loop's, :class:`mbw.prior.training.PriorTraining`; Lightning's through
        :meth:`configure_optimizers`)."""
        # fused: one kernel per step instead of ~10 small ops per parameter (deterministic)
        t = self.training_config
        opt = torch.optim.AdamW(self.parameters(), lr=t.lr, weight_decay=t.weight_decay, fused=True)
        # cosine decay of the learning rate to 5% over the step limit
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, t.max_steps), eta_min=0.05 * t.lr)
        return opt, sched

    def configure_optimizers(self) -> OptimizerLRSchedulerConfig:
        opt, sched = self.optimizer_and_schedule()
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

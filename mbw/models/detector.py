"""The 2D heatmap keypoint detector (HRNet, trained from scratch) and its checkpoint loader.

:class:`KeypointDetector` is a LightningModule: HRNet features at stride 4 -> a 1x1 head with
one heatmap per joint. Training uses Gaussian targets and an MSE loss weighted per joint
(missing joints and joints pushed out of the crop by augmentation weigh 0), colour jitter and
blur on the augmented crops, AdamW with warm-up and cosine decay. Validation on the held-out
split logs ``val/loss``, ``val/pck`` (PCK@``pck_threshold`` of the keypoints' box diagonal) and
``val/nme`` (mean error / box diagonal). Predictions are decoded to sub-pixel heatmap peaks,
mapped back to full-image pixels, and keep each joint's heatmap peak value (``peak``); running a
detector over a whole sequence is :func:`mbw.inference.predict_keypoints`.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
from pathlib import Path
from typing import Any, Protocol, cast

import lightning as L
import torch
import torch.nn.functional as F
from lightning.pytorch.utilities import rank_zero_info
from torch import Tensor, nn

from mbw.boxes import box_diagonal
from mbw.codecs.crops import CropBatch
from mbw.codecs.heatmaps import HeatmapCodec
from mbw.errors import ConfigError, InputError
from mbw.io.checkpoint import load_checkpoint
from mbw.models.augment import PhotometricAugment
from mbw.models.backbones import INPUT_MULTIPLE, build_backbone
from mbw.skeleton import Skeleton

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)
_CODEC = HeatmapCodec()


class DetectorHParams(Protocol):
    """:attr:`KeypointDetector.hparams` as typed attributes (see the class's arguments)."""

    num_joints: int
    backbone: str
    codec: dict[str, Any]  # HeatmapCodec.as_dict(); the model's codec is :attr:`KeypointDetector.codec`
    lr: float
    weight_decay: float
    flip_pairs: list[tuple[int, int]]
    init_weights: str | None
    joint_names: list[str] | None
    bones: list[tuple[int, int]] | None
    flip_test: bool
    photometric: bool
    pck_threshold: float
    warmup_steps: int
    schedule_epochs: int | None
    seed: int


class KeypointDetector(L.LightningModule):
    """HRNet heatmap detector for ``num_joints`` keypoints.

    Args:
        num_joints: P.
        backbone: see :func:`mbw.models.backbones.available_backbones`.
        codec: crop size, heatmap size and target sigma (:class:`~mbw.codecs.heatmaps.HeatmapCodec`),
            saved in the checkpoint; ``mbw fit`` links it into the DataModule, which makes the
            training crops and targets with it.
        lr: AdamW learning rate (peak, after warm-up).
        weight_decay: AdamW weight decay.
        flip_pairs: left/right joint pairs, used by ``flip_test``.
        init_weights: optional local file with initial weights (a Lightning checkpoint or a
            state dict of this model or of its backbone); None trains from scratch.
        joint_names: the skeleton's joint names, saved so a checkpoint can be matched to a
            skeleton (filled in from the datamodule's skeleton at fit time when None).
        bones: the skeleton's bones, saved for drawing.
        flip_test: average the heatmaps of the crop and its mirror image at prediction time
            (needs left/right ``flip_pairs``: without them it is off, since a mirrored left
            joint would be averaged with itself instead of its right twin).
        photometric: colour jitter and blur on crops the dataset marks as augmented.
        pck_threshold: the validation PCK threshold, as a fraction of the box diagonal.
        warmup_steps: linear learning-rate warm-up steps at the start of each schedule.
        schedule_epochs: the learning rate warms up and follows a cosine down to 2% of ``lr``
            over this many epochs, then starts again (``mbw fit`` sets it to the bootstrap's
            epochs per iteration, so every iteration gets a full schedule on its labeled set);
            None: one schedule over all of the trainer's epochs. Sized in epochs, so a labeled
            set that grows (more batches per epoch) gets the same schedule.
        seed: seed of the photometric augmentation (reseeded per batch from it, the epoch and
            the batch index, so a resumed run draws the same augmentations).
        head_channels: the width of the head's hidden 1x1 layer (None: half the backbone's
            output channels, at least 32).
    """

    mean: Tensor  # (1, 3, 1, 1) buffer: ImageNet channel means
    std: Tensor  # (1, 3, 1, 1) buffer: ImageNet channel stds

    def __init__(
        self,
        num_joints: int,
        backbone: str = "hrnet_w32",
        codec: HeatmapCodec = _CODEC,
        lr: float = 1e-3,
        weight_decay: float = 1e-4,
        flip_pairs: list[tuple[int, int]] | None = None,
        init_weights: str | None = None,
        joint_names: list[str] | None = None,
        bones: list[tuple[int, int]] | None = None,
        flip_test: bool = False,
        photometric: bool = True,
        pck_threshold: float = 0.1,
        warmup_steps: int = 50,
        schedule_epochs: int | None = None,
        seed: int = 0,
        head_channels: int | None = None,
    ) -> None:
        super().__init__()
        if joint_names is not None and len(joint_names) != num_joints:
            raise ValueError(f"{len(joint_names)} joint names for num_joints={num_joints}")
        flip_pairs = [(int(a), int(b)) for a, b in flip_pairs or []]
        if isinstance(codec, dict):  # Lightning's load_from_checkpoint passes the saved plain values
            codec = HeatmapCodec(**codec)
        self.check_settings(schedule_epochs=schedule_epochs, head_channels=head_channels,
                            input_size=codec.input_size)
        self.save_hyperparameters()
        self.hparams["flip_pairs"] = flip_pairs
        self.hparams["codec"] = codec.as_dict()  # plain values: checkpoints hold no objects of ours
        self.codec = codec
        self.backbone = build_backbone(backbone)
        c = self.backbone.out_channels
        mid = max(32, c // 2) if head_channels is None else int(head_channels)
        self.head = nn.Sequential(
            nn.Conv2d(c, mid, 1, bias=False),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, num_joints, 1),
        )
        last = cast(nn.Conv2d, self.head[-1])
        assert last.bias is not None  # built with a bias
        nn.init.normal_(last.weight, std=1e-3)
        nn.init.zeros_(last.bias)
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)
        self.photometric = PhotometricAugment() if photometric else None
        self.to(memory_format=torch.channels_last)
        if init_weights is not None:
            self.load_initial_weights(init_weights)
        self._val: list[Tensor] = []
        self._said_flip = False

    @staticmethod
    def check_settings(schedule_epochs: int | None = None, head_channels: int | None = None,
                       input_size: int | None = None) -> None:
        """ConfigError for the settings the constructor refuses (``mbw fit`` checks them while
        parsing, before the DataModule or the detector is built); ``input_size`` is the codec's."""
        if input_size is not None and input_size % INPUT_MULTIPLE:
            raise ConfigError(f"model: codec.input_size must be a multiple of {INPUT_MULTIPLE} (the stride of the "
                              f"HRNet backbone's coarsest branch), got {input_size}")
        if schedule_epochs is not None and schedule_epochs < 1:
            raise ConfigError(f"model: schedule_epochs must be >= 1 or None, got {schedule_epochs}")
        if head_channels is not None and head_channels < 1:
            raise ConfigError(f"model: head_channels must be >= 1 or None, got {head_channels}")

    # -- skeleton ------------------------------------------------------------------------------
    @classmethod
    def from_skeleton(cls, skeleton: Skeleton, **kwargs: Any) -> KeypointDetector:
        """A detector for ``skeleton`` (joint names, bones and flip pairs saved in the hparams)."""
        return cls(
            num_joints=skeleton.num_joints,
            joint_names=list(skeleton.names),
            bones=list(skeleton.bones),
            flip_pairs=list(skeleton.pairs),
            **kwargs,
        )

    @property
    def hp(self) -> DetectorHParams:
        """:attr:`hparams` with typed attributes (Lightning types it a plain mapping)."""
        return cast(DetectorHParams, self.hparams)

    @property
    def skeleton(self) -> Skeleton:
        """The skeleton saved in the hparams (generic names when none was given)."""
        hp = self.hp
        names = hp.joint_names or [f"j{i}" for i in range(hp.num_joints)]
        return Skeleton(
            names=tuple(names),
            bones=tuple((a, b) for a, b in hp.bones or []),
            pairs=tuple((a, b) for a, b in hp.flip_pairs or []),
        )

    def load_initial_weights(self, path: str | os.PathLike) -> None:
        """Load weights from a local file: a Lightning checkpoint or a (backbone) state dict."""
        path = Path(path)
        if not path.is_file():
            raise InputError(path, "initial weights file not found")
        try:
            state = load_checkpoint(path)
        except InputError:
            raise
        except Exception as exc:
            raise InputError(path, f"not a readable weights file ({type(exc).__name__})") from None
        state = state.get("state_dict", state) if isinstance(state, dict) else state
        if not isinstance(state, dict):
            raise InputError(path, "expected a state dict")
        own = self.state_dict()
        candidates = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
        if not candidates:  # a bare backbone state dict
            candidates = {
                f"backbone.{k}": v
                for k, v in state.items()
                if f"backbone.{k}" in own and own[f"backbone.{k}"].shape == v.shape
            }
        if not candidates:
            raise InputError(path, "no tensor in this file matches the detector's layers")
        self.load_state_dict(candidates, strict=False)

    # -- network -------------------------------------------------------------------------------
    def forward(self, images: Tensor) -> Tensor:
        """(B, 3, S, S) float in [0, 1] -> (B, P, h, h) heatmaps."""
        x = ((images - self.mean) / self.std).contiguous(memory_format=torch.channels_last)
        hm = self.head(self.backbone(x))  # (B, P, S/4, S/4)
        h = self.codec.heatmap_size
        if hm.shape[-1] != h or hm.shape[-2] != h:
            hm = F.interpolate(hm, size=(h, h), mode="bilinear", align_corners=False)
        return hm

    @property
    def flips(self) -> bool:
        """Whether prediction averages in the mirrored crop: ``flip_test`` with left/right pairs."""
        return bool(self.hp.flip_test and self.hp.flip_pairs)

    def _say_flip_off(self) -> None:
        if self.hp.flip_test and not self.hp.flip_pairs and not self._said_flip:
            self._said_flip = True
            rank_zero_info("mbw: flip_test is off: the skeleton has no left/right pairs (name the joints "
                           "left_*/right_* or give 'pairs' in skeleton.json to use it)")

    def setup(self, stage: str) -> None:
        self._say_flip_off()

    def predict_crops(self, images: Tensor) -> tuple[Tensor, Tensor]:
        """(B, 3, S, S) -> keypoints (B, P, 2) in crop pixels and their heatmap peak (B, P)."""
        hm = self(images).float()  # (B, P, h, h)
        if self.flips:
            perm = self.skeleton.flip_permutation()
            hm_f = self(images.flip(-1)).float().flip(-1)[:, perm]
            hm = 0.5 * (hm + hm_f)
        return self.codec.decode(hm)

    # -- training ------------------------------------------------------------------------------
    @staticmethod
    def heatmap_loss(pred: Tensor, target: Tensor, weight: Tensor) -> Tensor:
        """Per-joint weighted MSE: pred, target (B, P, h, w), weight (B, P) -> scalar."""
        per_joint = ((pred.float() - target) ** 2).mean((-2, -1))  # (B, P)
        return (per_joint * weight).sum() / weight.sum().clamp_min(1.0)

    def training_step(self, batch: CropBatch, batch_idx: int) -> Tensor:
        images = batch["image"]
        if self.photometric is not None:
            aug = torch.as_tensor(batch.get("augmented", False), device=images.device).bool().expand(len(images))
            if aug.any():
                images = images.clone()
                images[aug] = self.photometric(images[aug])
        loss = self.heatmap_loss(self(images), batch["heatmap"], batch["weight"])
        self.log("train/loss", loss, prog_bar=True, on_step=True, on_epoch=True, batch_size=len(images))
        if self._trainer is not None and self.trainer.optimizers:
            self.log("train/lr", self.trainer.optimizers[0].param_groups[0]["lr"], on_step=True, on_epoch=False,
                     batch_size=len(images))
        return loss

    def on_validation_epoch_start(self) -> None:
        self._val = []

    def validation_step(self, batch: CropBatch, batch_idx: int) -> None:
        hm = self(batch["image"])
        loss = self.heatmap_loss(hm, batch["heatmap"], batch["weight"])
        self.log("val/loss", loss, on_epoch=True, batch_size=len(hm), sync_dist=True)
        pred, _ = self.codec.decode(hm.float())  # (B, P, 2) crop px
        gt = batch["keypoints"]  # (B, P, 2) crop px
        mask = torch.isfinite(gt).all(-1)  # (B, P)
        diag = box_diagonal(gt, mask).nan_to_num(1.0).clamp_min(1.0)  # (B,) at least 1 px
        err = torch.linalg.norm(pred - torch.nan_to_num(gt), dim=-1) / diag[:, None]  # (B, P)
        self._val.append(err[mask].detach().float().cpu())

    def on_validation_epoch_end(self) -> None:
        err = torch.cat(self._val) if self._val else torch.zeros(0)
        # always logged, so checkpoint selection never misses its metric (no joints: PCK 0)
        # synced over DDP ranks, so every rank restores the same best weights
        self.log("val/pck", (err < self.hp.pck_threshold).float().mean() if len(err) else torch.tensor(0.0),
                 sync_dist=True)
        self.log("val/nme", err.mean() if len(err) else torch.tensor(float("inf")), sync_dist=True)
        self._val = []

    def configure_optimizers(self) -> torch.optim.Optimizer:
        # the learning rate is set per batch by on_train_batch_start (lr_factor), in epochs
        return torch.optim.AdamW(self.parameters(), lr=self.hp.lr, weight_decay=self.hp.weight_decay)

    def lr_factor(self, epoch: int, batch_idx: int, num_batches: int) -> float:
        """The learning rate of batch ``batch_idx`` of ``num_batches`` in ``epoch``, as a fraction
        of ``lr``: linear warm-up over the first ``warmup_steps`` batches of a schedule (at most a
        tenth of it), then a cosine to 0.02 at the schedule's end (see ``schedule_epochs``)."""
        period = self.hp.schedule_epochs or max(1, int(self.trainer.max_epochs or 1))
        nb = max(1, int(num_batches))
        e = epoch % period
        warm = min(self.hp.warmup_steps, max(1, nb * period // 10))
        if e * nb + batch_idx < warm:
            return (e * nb + batch_idx + 1) / warm
        t = (e + batch_idx / nb) / period
        return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))

    def on_train_batch_start(self, batch: CropBatch, batch_idx: int) -> None:
        trainer = self.trainer
        # reseed per batch: a run resumed from last.ckpt then draws the same augmentations as an
        # uninterrupted one (Lightning checkpoints do not hold the RNG state, and what consumes
        # random numbers between an epoch's start and its first batch differs after a resume)
        torch.manual_seed(self.hp.seed * 1_000_003 + trainer.current_epoch * 100_003 + batch_idx)
        nb = trainer.num_training_batches
        lr = self.hp.lr * self.lr_factor(trainer.current_epoch, batch_idx, int(nb) if math.isfinite(nb) else 1)
        for opt in trainer.optimizers:
            for group in opt.param_groups:
                group["lr"] = lr

    def predict_step(self, batch: CropBatch, batch_idx: int) -> dict[str, Tensor]:
        xy, peak = self.predict_crops(batch["image"])
        A = batch["affine"].to(xy.dtype)  # (B, 2, 3) crop -> image
        img = xy @ A[:, :, :2].transpose(1, 2) + A[:, None, :, 2]  # (B, P, 2)
        return {"keypoints": img, "peak": peak, "frame": batch["frame"], "view": batch["view"]}


# -- checkpoints ----------------------------------------------------------------------------------
def load_detector(
    path: str | os.PathLike, skeleton: Skeleton | None = None, map_location: str | torch.device = "cpu"
) -> KeypointDetector:
    """Load a detector checkpoint (tensors and plain hparams only; no code runs from the file).

    Raises :class:`~mbw.errors.InputError` for a missing or unreadable file, a checkpoint that
    is not an mbw detector, or one trained on a skeleton other than ``skeleton``.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "checkpoint not found")
    if not path.is_file():
        raise InputError(path, "expected a detector checkpoint file (.ckpt), got a folder")
    try:
        ckpt = load_checkpoint(path, map_location)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(path, f"not a readable checkpoint ({type(exc).__name__})") from None
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not isinstance(hp, dict) or "num_joints" not in hp or "state_dict" not in ckpt:
        raise InputError(path, "not an mbw detector checkpoint (no detector hyperparameters)")
    if skeleton is not None:
        names = hp.get("joint_names")
        if hp["num_joints"] != skeleton.num_joints:
            raise InputError(
                path,
                f"checkpoint was trained on {hp['num_joints']} joints, the skeleton has {skeleton.num_joints}",
            )
        if names is not None and list(names) != list(skeleton.names):
            raise InputError(path, f"checkpoint was trained on another skeleton (joints {', '.join(names)})")
    # LightningCLI adds its own keys (``_class_path``, ``_instantiator``) to the saved hparams
    accepted = inspect.signature(KeypointDetector.__init__).parameters
    hp = {k: v for k, v in hp.items() if k in accepted and k != "self"}
    hp["init_weights"] = None
    codec = hp.get("codec")  # the sizes it was trained with, every one of them
    names = [f.name for f in dataclasses.fields(HeatmapCodec)]
    if not isinstance(codec, dict) or sorted(codec) != sorted(names):
        raise InputError(path, f"checkpoint has no valid heatmap codec (expected {', '.join(names)}, got {codec!r})")
    try:
        hp["codec"] = HeatmapCodec(**codec)
    except ConfigError as exc:
        raise InputError(path, f"checkpoint has no valid heatmap codec ({exc})") from None
    try:
        model = KeypointDetector(**hp)
        model.load_state_dict(ckpt["state_dict"])
    except (TypeError, RuntimeError, ValueError, ConfigError) as exc:
        raise InputError(path, f"checkpoint does not match the detector ({str(exc).splitlines()[0]})") from None
    return model.eval()

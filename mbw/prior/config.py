"""Settings of the shape prior (:class:`PriorConfig`, in typed parts), as ``mbw fit`` reads
them under ``bootstrap.prior`` and ``mbw lift --prior-set PART.FIELD=VALUE`` overrides them.

Accept threshold (``PriorConfig.threshold``, a :class:`~mbw.filters.ThresholdRule`): by default
``max(floor, factor * quantile(held-out trusted scores, q))`` = ``max(0.03, q95)`` of the scores
of the held-out trusted frames, which the prior never trained on; ``mode='mad'`` uses
``median + k * 1.4826 * MAD``; ``mode='fixed'`` with ``value`` sets an absolute threshold.
Nothing is min-max normalised, so a threshold means the same on every run.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal, TypeGuard, get_args

from mbw.filters import ThresholdRule, check_reduce
from mbw.models.nrsfm import PriorModelConfig, PriorTrainingConfig

__all__ = [
    "PriorConfig", "PriorModelConfig", "PriorRuntimeConfig", "PriorScoringConfig", "PriorTrainingConfig",
    "min_trusted_frames_needed",
]


#: Lightning-style accelerators the prior's training takes (:func:`~mbw.prior.training.training_device`)
Accelerator = Literal["cpu", "gpu", "cuda", "mps", "auto"]


def is_accelerator(name: str) -> TypeGuard[Accelerator]:
    """Whether ``name`` (a torch device type, as the bootstrap loop passes its trainer's) is an
    :data:`Accelerator` the prior trains on."""
    return name in get_args(Accelerator)


@dataclass
class PriorScoringConfig:
    """How a sample's score, acceptance and denoised joints come from its reprojection.

    Attributes:
        reduce: per-sample score from per-joint residuals: 'max', 'mean' or 'qXX'. The
            reprojection scored is the frame's one 3D shape seen by each of its views.
        standardize: divide each joint's residual by its typical value per view and joint
            (median over the samples given to ``fit``) before the score, rescaled to
            box-diagonal units: removes the prior's systematic errors (weak perspective).
        denoise_factor: ``W_hat`` keeps the candidate joints whose standardized residual is at
            most this times the threshold and replaces the others by the reprojection
            (None: every joint is replaced by the reprojection).
        min_joint_fraction: a sample is accepted only if at least this share of joints is present.
    """

    reduce: str = "max"
    standardize: bool = True
    denoise_factor: float | None = 1.0
    min_joint_fraction: float = 0.5

    def __post_init__(self) -> None:
        check_reduce(self.reduce)


@dataclass
class PriorRuntimeConfig:
    """Where and how the prior runs (no effect on results on a CPU).

    Attributes:
        accelerator: Lightning accelerator ('cpu', 'gpu', 'auto'); the bootstrap loop passes
            the outer trainer's.
        devices: Lightning devices of the training (a count, or device indices); the bootstrap
            loop passes the outer trainer's device (under DDP, each rank's own).
        progress_bar: show a progress bar of the training steps.
        score_batch: frames per inference batch.
        num_threads: torch intra-op threads while training and scoring on a CPU (None: torch's
            default). The network is tiny, so one thread is fastest; more threads only contend.
        parallel_restarts: with several ``training.restarts`` that all train to the end
            (``restart_steps`` None), train the restarts after the first in forked processes
            beside it, on the CPU's other cores (Linux, on a CPU with cores to spare; elsewhere one
            after the other). Each restart is seeded on its own, so the results are the same
            either way (:func:`mbw.prior.parallel.map_forked`).
    """

    accelerator: Accelerator = "cpu"
    devices: int | list[int] = 1
    progress_bar: bool = False
    score_batch: int = 2048
    num_threads: int | None = 1
    parallel_restarts: bool = True


@dataclass
class PriorConfig:
    """Settings of the shape prior, in parts (all typed, usable as a LightningCLI argument:
    ``--bootstrap.filter.config.training.max_steps 300``).

    Attributes:
        seed: seed of initialisation, splits and sampling.
        model: the network (:class:`PriorModelConfig`).
        training: training (:class:`PriorTrainingConfig`).
        scoring: scores, acceptance and denoising (:class:`PriorScoringConfig`).
        threshold: how the accept threshold is calibrated (:class:`~mbw.filters.ThresholdRule`).
        runtime: accelerator, threads, batch sizes (:class:`PriorRuntimeConfig`).
    """

    seed: int = 0
    model: PriorModelConfig = field(default_factory=PriorModelConfig)
    training: PriorTrainingConfig = field(default_factory=PriorTrainingConfig)
    scoring: PriorScoringConfig = field(default_factory=PriorScoringConfig)
    threshold: ThresholdRule = field(default_factory=ThresholdRule)
    runtime: PriorRuntimeConfig = field(default_factory=PriorRuntimeConfig)

    def with_overrides(self, assignments: list[str]) -> PriorConfig:
        """A copy with ``PART.FIELD=VALUE`` overrides applied (``training.max_steps=4000``,
        ``model.dims=256,128,64``, ``scoring.denoise_factor=none``, ``seed=3``), each value parsed
        and checked by jsonargparse against the field's type, as ``mbw fit`` parses
        ``--bootstrap.prior.PART.FIELD VALUE``. Unknown parts or fields, values that do not parse
        and choices not allowed raise ValueError."""
        from jsonargparse import ArgumentParser

        args = []
        for a in assignments:
            key, eq, text = a.partition("=")
            if not eq or not key.strip():
                raise ValueError(f"prior setting {a!r}: expected PART.FIELD=VALUE")
            text = text.strip()
            if "," in text and not text.startswith("["):  # a tuple written without brackets
                text = f"[{text}]"
            args.append(f"--prior.{key.strip()}={'null' if text.lower() == 'none' else text}")
        parser = ArgumentParser(exit_on_error=False)
        parser.add_argument("--prior", type=PriorConfig, default=copy.deepcopy(self))
        try:
            cfg = parser.instantiate(parser.parse_args(args)).prior
        except Exception as exc:  # jsonargparse's ArgumentError, or a part's own check (ConfigError)
            message = " ".join(str(exc).replace('"prior.', '"').split())
            if message.startswith("unrecognized arguments:"):
                names = [w.removeprefix("--prior.").partition("=")[0] for w in message.split()[2:]]
                message = "unknown setting " + ", ".join(map(repr, names))
            raise ValueError(f"prior setting {' '.join(assignments)!r}: {message}") from None
        cfg.model.dims = tuple(cfg.model.dims)
        return cfg

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (for saving; :meth:`from_dict` inverts it)."""
        d = dataclasses.asdict(self)
        d["model"]["dims"] = list(d["model"]["dims"])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PriorConfig:
        parts = {"model": PriorModelConfig, "training": PriorTrainingConfig, "scoring": PriorScoringConfig,
                 "threshold": ThresholdRule, "runtime": PriorRuntimeConfig}
        unknown = set(d) - set(parts) - {"seed"}
        if unknown:
            raise ValueError(f"unknown prior settings {sorted(unknown)}")
        kw: dict[str, Any] = {name: part(**d.get(name, {})) for name, part in parts.items()}
        kw["model"].dims = tuple(kw["model"].dims)
        return cls(seed=int(d.get("seed", 0)), **kw)


def min_trusted_frames_needed(config: PriorConfig | None = None) -> int:
    """Fewest trusted frames :meth:`ShapePriorFilter.fit` accepts."""
    return (config or PriorConfig()).training.min_trusted_frames

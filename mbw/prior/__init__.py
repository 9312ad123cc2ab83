"""The shape prior for the bootstrap loop and ``mbw lift``: the public entry of the package.

:class:`ShapePriorFilter` wraps :class:`~mbw.models.nrsfm.NRSfMPrior` behind the
:class:`~mbw.filters.OutlierFilter` interface::

    flt = ShapePriorFilter(PriorConfig(seed=0)).fit(W, trusted)   # W (N, V, P, 2), trusted (N, V)
    res = flt.score(W)                                            # FilterResult

Modules, one job each:

* :mod:`mbw.prior.config`: the settings (:class:`PriorConfig` and its parts), ``PART.FIELD=VALUE``
  overrides (parsed by jsonargparse);
* :mod:`mbw.prior.data`: the split into training and held-out frames, the training batches;
* :mod:`mbw.prior.training`: the training loop (it can stop and go on), its device and threads;
* :mod:`mbw.prior.filter`: :class:`ShapePriorFilter` (fit, predict, score);
* :mod:`mbw.prior.persistence`: the prior on disk.
"""

from mbw.prior.config import (
    PriorConfig,
    PriorModelConfig,
    PriorRuntimeConfig,
    PriorScoringConfig,
    PriorTrainingConfig,
    min_trusted_frames_needed,
)
from mbw.prior.filter import MIN_SAMPLE_JOINTS, ShapePriorFilter
from mbw.prior.training import PriorTraining, training_device

__all__ = [
    "MIN_SAMPLE_JOINTS", "PriorConfig", "PriorModelConfig", "PriorRuntimeConfig", "PriorScoringConfig",
    "PriorTraining", "PriorTrainingConfig", "ShapePriorFilter", "min_trusted_frames_needed", "training_device",
]

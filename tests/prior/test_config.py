"""Tests of the shape prior's settings (:mod:`mbw.prior.config`): the dict round trip and the
``PART.FIELD=VALUE`` overrides, parsed and checked by jsonargparse."""

from __future__ import annotations

import pytest

from mbw.prior import PriorConfig


def test_config_round_trips_through_a_dict_and_rejects_unknown_parts(prior_config) -> None:
    d = prior_config.to_dict()
    assert PriorConfig.from_dict(d) == prior_config
    with pytest.raises(ValueError, match="max_steps"):
        PriorConfig.from_dict({"max_steps": 10})  # the flat layout of older versions


def test_with_overrides_parses_by_field_type_and_rejects_unknown_names() -> None:
    cfg = PriorConfig().with_overrides(["model.dims=96,48,24", "training.lr=0.01", "seed=3",
                                        "scoring.standardize=false", "scoring.denoise_factor=none"])
    assert cfg.model.dims == (96, 48, 24) and cfg.training.lr == 0.01 and cfg.seed == 3
    assert cfg.scoring.standardize is False and cfg.scoring.denoise_factor is None
    assert PriorConfig().model.dims == (256, 128, 64)  # a copy: the default is untouched
    again = PriorConfig(seed=5).with_overrides(["model.dims=[8, 4]"])  # on top of the config, brackets allowed
    assert again.seed == 5 and again.model.dims == (8, 4)
    for bad in ("model.nope=1", "nope.dims=1", "training.max_steps=x", "model", "scoring.standardize=maybe",
                "model.shape_rank=3", "training.distill_weight=1", "scoring.mode=view"):
        with pytest.raises(ValueError, match="prior setting"):
            PriorConfig().with_overrides([bad])


def test_with_overrides_checks_choices_like_the_config_does() -> None:
    """``PART.FIELD=VALUE`` (``mbw lift --prior``) rejects what ``mbw fit`` rejects at parse time."""
    assert PriorConfig().with_overrides(["training.loss=l2", "scoring.reduce=q90"]).training.loss == "l2"
    for bad, says in (("training.loss=l1", "training.loss.*'gm', 'huber', 'l2'.*l1"),
                      ("model.code_head=mlp", "code_head.*'factor', 'gram'"), ("model.depth=3", "unknown setting"),
                      ("scoring.reduce=median", "unknown score reduction"), ("threshold.mode=iqr", "mode.*'quantile'")):
        with pytest.raises(ValueError, match=says):
            PriorConfig().with_overrides([bad])

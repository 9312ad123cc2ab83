"""Tests for mbw.bootstrap.select: candidate choice, manual labels kept, revoke, frames to label."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.bootstrap.select import (
    Candidate,
    SelectConfig,
    frames_to_label,
    frames_to_label_csv,
    select_labels,
)
from mbw.labels import LabelSet, Source


def _cand(W, score, accept, source=Source.DETECTOR, shift=0.0):
    n, v, p, _ = W.shape
    return Candidate(W=W, source=source, W_hat=W + shift, score=np.asarray(score, float),
                     residual=np.repeat(np.asarray(score, np.float32)[..., None], p, -1),
                     accept=np.asarray(accept, bool))


def _prev(n=4, v=2, p=3):
    W = np.full((n, v, p, 2), np.nan, np.float32)
    W[0] = 1.0
    manual = np.zeros((n, v), bool)
    manual[0] = True
    return LabelSet(W=W, manual=manual)


def test_manual_kept_and_best_accepted_candidate_wins():
    prev = _prev()
    n, v, p = 4, 2, 3
    a = np.full((n, v, p, 2), 10.0, np.float32)
    b = np.full((n, v, p, 2), 20.0, np.float32)
    sa = np.full((n, v), 0.02)
    sb = np.full((n, v), 0.01)
    acc_a = np.ones((n, v), bool)
    acc_b = np.ones((n, v), bool)
    acc_b[2, 1] = False  # b rejected here: a wins although b scores lower
    out = select_labels(prev, [_cand(a, sa, acc_a, Source.FLOW, shift=0.5), _cand(b, sb, acc_b, shift=0.5)],
                        SelectConfig())
    np.testing.assert_array_equal(out.W[0], prev.W[0])
    assert out.source[0, 0] == Source.MANUAL and out.accepted[0].all()
    assert out.W[1, 0, 0, 0] == 20.5  # denoised b
    assert out.source[1, 0] == Source.DETECTOR
    assert out.W[2, 1, 0, 0] == 10.5 and out.source[2, 1] == Source.FLOW
    assert out.accepted.all()


def test_rejected_keeps_raw_candidate_and_revoke_choice():
    prev = _prev()
    prev.accepted[3, 0] = True
    prev.W[3, 0] = 5.0
    prev.source[3, 0] = Source.FLOW
    n, v, p = 4, 2, 3
    a = np.full((n, v, p, 2), 10.0, np.float32)
    rej = np.zeros((n, v), bool)
    out = select_labels(prev, [_cand(a, np.full((n, v), 0.5), rej, shift=1.0)], SelectConfig(revoke=True))
    assert not out.accepted[1:].any()
    assert out.W[1, 0, 0, 0] == 10.0  # raw, not denoised
    kept = select_labels(prev, [_cand(a, np.full((n, v), 0.5), rej)], SelectConfig(revoke=False))
    assert kept.accepted[3, 0] and kept.W[3, 0, 0, 0] == 5.0 and kept.source[3, 0] == Source.FLOW


def test_missing_joints_stay_missing_and_too_few_joints_rejected():
    prev = _prev(p=4)
    n, v, p = 4, 2, 4
    a = np.full((n, v, p, 2), 10.0, np.float32)
    a[1, 0, 0] = np.nan  # one joint missing: the sample is still usable
    a[2, 0, :3] = np.nan  # 3 of 4 missing: too few
    out = select_labels(prev, [_cand(a, np.full((n, v), 0.01), np.ones((n, v), bool))], SelectConfig())
    assert out.accepted[1, 0] and np.isnan(out.W[1, 0, 0]).all() and np.isfinite(out.W[1, 0, 1:]).all()
    assert not out.accepted[2, 0]


def test_frames_to_label_groups_stretches():
    prev = _prev(n=10, v=2)
    labels = prev.copy()
    labels.accepted[:] = True
    labels.accepted[3:6, 0] = False
    labels.accepted[4, 1] = False
    labels.accepted[8, 1] = False
    labels.residual[:] = 0.01
    labels.residual[4, 0] = 0.3
    rows = frames_to_label(labels)
    assert [r["stretch_start"] for r in rows] == [3, 8]
    assert rows[0]["frame"] == 4 and rows[0]["views_rejected"] == 2 and rows[0]["rank"] == 1
    text = frames_to_label_csv(rows, ["CAM_1", "CAM_2"])
    assert text.splitlines()[0] == "rank,frame,views,views_rejected,residual,stretch_start,stretch_end,stretch_length"
    assert rows[0]["residual"] == pytest.approx(0.3)  # the stretch's worst sample residual
    assert "CAM_1;CAM_2" in text.splitlines()[1]


def test_joints_are_decided_one_by_one_and_manual_joints_are_always_accepted():
    from mbw.labels import JointState
    from mbw.likelihood import LikelihoodModel

    prev = _prev()
    n, v, p = 4, 2, 3
    W = np.full((n, v, p, 2), 10.0, np.float32)
    W[2, 0, 2] = np.nan  # a missing joint
    residual = np.full((n, v, p), 0.01, np.float32)
    residual[1, 0, 1] = 0.2  # one joint far off the prior: the sample is rejected by the filter ...
    conf = np.full((n, v, p), 0.9, np.float32)
    conf[3, 1, 0] = 0.1  # one low heatmap peak
    cand = Candidate(W=W, source=Source.DETECTOR, W_hat=W + 1, score=residual.max(-1),
                     residual=residual, accept=residual.max(-1) <= 0.05, threshold=0.05, peak=conf)
    config = SelectConfig(min_peak=0.3)
    out = select_labels(prev, [cand], config)
    assert (out.joint_state[0] == JointState.ACCEPTED).all() and (out.likelihood[0] == 1).all()  # manual
    assert not out.accepted[1, 0] and (out.joint_state[1, 0] == JointState.REJECTED).all()
    assert out.accepted[3, 1] and list(out.joint_state[3, 1]) == [JointState.REJECTED, JointState.ACCEPTED,
                                                            JointState.ACCEPTED]
    assert out.W[3, 1, 0, 0] == 10.0 and out.W[3, 1, 1, 0] == 11.0  # only trusted joints are denoised
    assert np.isnan(out.training_W()[3, 1, 0]).all() and (out.training_W()[3, 1, 1] == 11.0).all()
    assert out.joint_state[2, 0, 2] == JointState.NONE and np.isnan(out.likelihood[2, 0, 2])
    assert not out.complete[3, 1] and out.complete[2, 1]
    # ... unless partial samples are allowed: then its other joints are trained on
    part = select_labels(prev, [cand], SelectConfig(min_peak=0.3, partial=True))
    assert part.accepted[1, 0] and list(part.joint_state[1, 0]) == [JointState.ACCEPTED, JointState.REJECTED,
                                                              JointState.ACCEPTED]
    # the likelihood follows the model: lower for the far joint and for the weak heatmap peak
    lik = out.likelihood
    assert lik[1, 0, 1] < lik[1, 0, 0] and lik[3, 1, 0] < lik[3, 1, 1]
    want = LikelihoodModel()(np.float64(0.01 / 0.05), np.float64(0.9))
    np.testing.assert_allclose(lik[2, 1, 0], want, rtol=1e-6)
    assert ((lik[1:] > 0) & (lik[1:] < 1))[np.isfinite(lik[1:])].all()


def test_per_joint_selection_by_likelihood_takes_each_joint_on_its_own_evidence():
    from mbw.labels import JointState

    prev = _prev()
    n, v, p = 4, 2, 3
    W = np.full((n, v, p, 2), 10.0, np.float32)
    residual = np.full((n, v, p), 0.01, np.float32)
    residual[1, 0, 1] = 0.5  # far off the prior
    conf = np.full((n, v, p), 0.95, np.float32)
    conf[2, 1, :2] = 0.2  # two weak heatmap peaks: a sample with too few good joints left
    cand = Candidate(W=W, source=Source.DETECTOR, W_hat=W, score=residual.max(-1), residual=residual,
                     accept=residual.max(-1) <= 0.05, threshold=0.05, peak=conf)
    out = select_labels(prev, [cand], SelectConfig(min_likelihood=0.7, partial=True, joint_factor=100.0))
    assert out.accepted[1, 0] and list(out.joint_state[1, 0]) == [JointState.ACCEPTED, JointState.REJECTED,
                                                            JointState.ACCEPTED]
    assert not out.accepted[2, 1] and (out.joint_state[2, 1] == JointState.REJECTED).all()
    assert out.accepted[3].all() and (out.likelihood[3] >= 0.7).all()


def test_joints_the_swap_correction_exchanged_are_corrected_when_trusted():
    from mbw.labels import JointState

    prev = _prev()
    n, v, p = 4, 2, 3
    W = np.full((n, v, p, 2), 10.0, np.float32)
    score = np.full((n, v), 0.01)
    accept = np.ones((n, v), bool)
    accept[3, 0] = False
    cand = _cand(W, score, accept)
    cand.threshold = 0.02
    cand.corrected = np.zeros((n, v, p), bool)
    cand.corrected[1, 1, :2] = True  # exchanged, trusted
    cand.corrected[3, 0, :2] = True  # exchanged, but its sample is rejected
    out = select_labels(prev, [cand], SelectConfig())
    assert (out.joint_state[1, 1, :2] == JointState.CORRECTED).all() and out.joint_state[1, 1, 2] == JointState.ACCEPTED
    assert (out.joint_state[3, 0] == JointState.REJECTED).all()
    assert (out.joint_state[0] == JointState.ACCEPTED).all()  # manual
    assert out.trusted[1, 1, :2].all()  # the detector trains on corrected joints


def test_final_trust_follows_the_likelihood_in_accepted_samples_only():
    from mbw.bootstrap.select import final_trust
    from mbw.labels import JointState

    n, v, p = 3, 2, 4
    W = np.full((n, v, p, 2), 5.0, np.float32)
    W[2, 1, 3] = np.nan  # missing
    manual = np.zeros((n, v), bool)
    manual[0, 0] = True
    accepted = np.ones((n, v), bool)
    accepted[2, 0] = False  # a sample the prior rejected: its joints stay untrusted
    state = np.full((n, v, p), JointState.ACCEPTED, np.int8)
    state[1, 0] = [JointState.REJECTED, JointState.REJECTED, JointState.CORRECTED, JointState.ACCEPTED]
    state[2, 0] = JointState.REJECTED
    state[2, 1, 3] = JointState.NONE
    lik = np.full((n, v, p), 0.9, np.float32)
    lik[0, 0] = 0.1  # manual: never judged
    lik[1, 0] = [0.8, 0.2, 0.3, np.nan]  # promoted, left out, corrected but unlikely, no likelihood
    lik[1, 1, 0] = 0.5  # accepted but unlikely
    lik[2, 1, 3] = np.nan
    labels = LabelSet(W=W, manual=manual, accepted=accepted, joint_state=state, likelihood=lik)
    out = final_trust(labels, 0.7)
    assert list(out.joint_state[1, 0]) == [JointState.ACCEPTED, JointState.REJECTED, JointState.REJECTED,
                                           JointState.ACCEPTED]
    assert out.joint_state[1, 1, 0] == JointState.REJECTED and out.trusted[1, 1, 1:].all()
    assert out.trusted[0, 0].all()  # manual labels stay trusted whatever their stored likelihood
    assert not out.trusted[2, 0].any() and out.joint_state[2, 1, 3] == JointState.NONE
    assert np.array_equal(out.W, W, equal_nan=True) and np.array_equal(out.accepted, accepted)
    assert np.array_equal(labels.joint_state, state)  # the input is not modified
    assert np.array_equal(final_trust(labels, 0.0).joint_state, state)


def test_a_trust_likelihood_outside_0_1_is_a_config_error():
    from mbw.errors import ConfigError

    with pytest.raises(ConfigError, match="trust_likelihood"):
        SelectConfig(trust_likelihood=1.5)

"""What `mbw evaluate` and the report tell a user: per-joint precision and coverage (visible and
occluded apart), the precision of the per-sample flag, the outlier AP and PCK by a named bone."""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from mbw.evaluation import evaluate_labels, reference_bone
from mbw.labels import JointState, LabelSet
from mbw.skeleton import Skeleton


def scene(n=10, v=2, p=4):
    rng = np.random.default_rng(0)
    W_gt = rng.uniform(0, 100, (n, v, p, 2))
    W_gt[..., 0, :] = 0.0
    W_gt[..., 1, :] = 100.0  # every box diagonal is 100 * sqrt(2)
    visible = np.ones((n, v, p), bool)
    visible[:, :, 3] = False
    return W_gt, visible


def test_joint_precision_and_coverage_count_trusted_joints_visible_and_occluded_apart():
    W_gt, visible = scene()
    W = W_gt.copy()
    W[0, 0, 2] += 50.0  # a wrong joint, trusted
    W[1, 0, 3] += 50.0  # a wrong occluded joint, rejected
    joint = np.full(W.shape[:3], JointState.ACCEPTED, np.int8)
    joint[1, 0, 3] = JointState.REJECTED
    joint[2, 1, 2] = JointState.CORRECTED
    manual = np.zeros(W.shape[:2], bool)
    manual[5] = True
    labels = LabelSet(W=W, manual=manual, accepted=np.ones(W.shape[:2], bool), joint_state=joint)
    m = evaluate_labels(labels, SimpleNamespace(W=W_gt, visible=visible))
    assert m["joint_precision"] == pytest.approx(78 / 79) and m["joint_coverage"] == pytest.approx(79 / 80)
    assert m["joint_precision/visible"] == pytest.approx(59 / 60) and m["joint_coverage/visible"] == 1.0
    assert m["joint_precision/occluded"] == 1.0 and m["joint_coverage/occluded"] == pytest.approx(19 / 20)
    assert m["joint_precision_pseudo"] == pytest.approx(70 / 71)
    # the flag is set where every joint is trusted: all samples but (1, 0); of those, (0, 0) is wrong
    assert m["flag_coverage"] == pytest.approx(19 / 20) and m["flag_precision"] == pytest.approx(18 / 19)


def test_outlier_ap_ranks_the_wrong_samples_by_their_score():
    W_gt, visible = scene()
    W = W_gt.copy()
    W[[2, 4, 6], 1, 2] += 40.0
    score = np.full(W.shape[:3], 0.01, np.float32)
    labels = LabelSet(W=W, manual=np.zeros(W.shape[:2], bool), residual=score)
    gt = SimpleNamespace(W=W_gt, visible=visible)
    score[[2, 4, 6], 1, 2] = 0.3
    assert evaluate_labels(labels, gt)["outlier_ap"] == 1.0
    labels.residual = np.where(labels.residual > 0.2, 0.001, 0.01 + np.arange(W.shape[0])[:, None, None] * 1e-3)
    assert evaluate_labels(labels, gt)["outlier_ap"] < 0.3  # the wrong ones ranked last


def test_pck_by_the_head_bone_and_which_bone_that_is():
    human = Skeleton(names=("hip", "neck_nose", "head", "left_wrist"), bones=((0, 1), (1, 2), (0, 3)))
    assert reference_bone(human) == (2, 1)
    assert reference_bone(Skeleton(names=("tail", "neck", "nose"), bones=((0, 1), (1, 2)))) == (2, 1)
    assert reference_bone(Skeleton(names=("a", "b"), bones=((0, 1),))) is None
    W_gt, visible = scene()
    W_gt[..., 2, :] = W_gt[..., 3, :] + [10.0, 0.0]  # the bone is 10 px long, the box diagonal ~141
    W = W_gt + [5.0, 0.0]  # every joint 5 px off: half a bone, 3.5% of the diagonal
    m = evaluate_labels(LabelSet(W=W, manual=np.zeros(W.shape[:2], bool)), SimpleNamespace(W=W_gt), bone=(2, 3))
    assert m["pck_auc_bone"] == 0.0 and m["pck_auc"] > 0.8
    W = W_gt + [1.0, 0.0]  # a tenth of the bone: correct at half of the 0-0.2 thresholds
    m = evaluate_labels(LabelSet(W=W, manual=np.zeros(W.shape[:2], bool)), SimpleNamespace(W=W_gt), bone=(2, 3))
    assert m["pck_auc_bone"] == pytest.approx(0.5, abs=0.06)


def test_a_view_without_the_head_bone_is_left_out_of_its_pck_quietly():
    W_gt, _ = scene()
    W_gt[..., 2, :] = W_gt[..., 3, :] + [10.0, 0.0]
    W_gt[:, 1, 2] = np.nan  # the head never labeled in view 1: no bone length there
    W = W_gt + [1.0, 0.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        m = evaluate_labels(LabelSet(W=W, manual=np.zeros(W.shape[:2], bool)), SimpleNamespace(W=W_gt), bone=(2, 3))
    one_view = evaluate_labels(LabelSet(W=W[:, :1], manual=np.zeros((len(W), 1), bool)),
                               SimpleNamespace(W=W_gt[:, :1]), bone=(2, 3))
    assert m["pck_auc_bone"] == one_view["pck_auc_bone"] == pytest.approx(0.5, abs=0.06)


def test_likelihood_evidence_is_each_pseudo_label_joint_with_its_ratio_peak_and_truth():
    from mbw.evaluation import likelihood_evidence
    from mbw.labels import Source

    W_gt = np.zeros((2, 1, 3, 2), np.float32)
    W_gt[..., 1, :] = [30.0, 40.0]  # box diagonal 50
    W = W_gt.copy()
    W[1, 0, 2] += [2.0, 0.0]  # 4% off: right at 0.05, wrong at 0.03
    W[1, 0, 0] = np.nan  # missing: left out
    labels = LabelSet(W=W, manual=np.array([[True], [False]]), residual=np.full((2, 1, 3), 0.02, np.float32),
                      source=np.array([[Source.MANUAL], [Source.DETECTOR]], np.int8),
                      likelihood=np.full((2, 1, 3), 0.7, np.float32), meta={"threshold": 0.04})
    peak = np.arange(6, dtype=np.float32).reshape(2, 1, 3) / 10
    ev = likelihood_evidence(labels, W_gt, peak, tolerance=0.05)
    np.testing.assert_allclose(ev["ratio"], [0.5, 0.5])  # frame 1's joints 1 and 2 only
    np.testing.assert_allclose(ev["peak"], [0.4, 0.5])
    assert ev["right"].tolist() == [True, True] and np.allclose(ev["likelihood"], 0.7)
    assert likelihood_evidence(labels, W_gt, peak, tolerance=0.03)["right"].tolist() == [True, False]
    labels.source[1, 0] = Source.FLOW  # no heatmap behind a flow track
    assert np.isnan(likelihood_evidence(labels, W_gt, peak)["peak"]).all()

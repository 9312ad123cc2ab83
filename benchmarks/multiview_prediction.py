"""Each view's joint predicted from the other views: could it correct the detector's wrong joints?
(static cameras; measured, not in the loop).

For one iteration of a finished run (its ``candidates.npz``: the detections the iteration chose
from) and the scene's ground truth, each view's joints are predicted from the other views' joints
by three geometries:

* ``affine``: the windowed rank-3 affine space of the views (:func:`mbw.swaps.fit_affine_views`);
  each frame's joint columns of the other views, least squares in that space, give the view's rows;
* ``epipolar transfer``: fundamental matrices from all frames' detections (OpenCV RANSAC, 1 px);
  the joint is where the epipolar lines of the two other views' joints cross (3 views);
* ``projective``: a projective reconstruction from all frames (Hartley-normalised views,
  ``P1 = [I|0]``, ``P2`` from the RANSAC ``F12``, ``P3`` resected from the triangulated inliers by
  a reweighted DLT); the joint is triangulated from the two other views and projected (3 views).

A detection is *wrong* when it is more than 5% of the true box diagonal off; a prediction is
*right* when it is within 5%. The *disagreement* is the distance between prediction and detection
(box diagonals). The first table: per method, the visible joints with a prediction, the wrong
share, the share of wrong joints and of all joints the prediction gets right, the median error of
prediction and detection, the average precision of the disagreement at ranking the wrong joints
first (and of ``1 - heatmap peak`` on the same joints, for comparison), and the PCK AUC of the
detections. The second: replacing every detection whose disagreement exceeds ``tau`` by its
prediction: the replaced share, the wrong share among them, the wrong joints it fixes, the right
ones it breaks, the wrong share and PCK AUC after.

    OMP_NUM_THREADS=1 python -m benchmarks.multiview_prediction --run RUN --scene SCENE [--iteration K] [--json PATH]
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np

from benchmarks.table import Report, Table, add_json_argument

#: a prediction or detection within this share of the true box diagonal is right
RIGHT = 0.05
TAUS = (0.05, 0.1, 0.2)


def _homogeneous(x: np.ndarray) -> np.ndarray:
    """(..., 2) -> (..., 3) with a trailing 1."""
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], -1)


def predict_affine(W: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """(N, V, P, 2) -> each view's joints from the other views under the windowed affine space of
    :func:`mbw.swaps.fit_affine_views` (NaN where a frame has no space), in the columns the space
    was fitted in (:func:`mbw.swaps.view_columns`)."""
    from mbw.swaps import fit_affine_views, view_columns

    N, V, P, _ = W.shape
    views = fit_affine_views(W.astype(np.float32))
    cols, _, centre = view_columns(W, views.scale)
    U = views.basis  # (N, 2V, 3)
    fitted = np.isfinite(U).all((1, 2))
    pred = np.full_like(W, np.nan)
    for v in range(V):
        rows = np.array([r for r in range(2 * V) if r // 2 != v])
        coef = np.linalg.pinv(U[fitted][:, rows]) @ cols[fitted][:, rows]  # (M, 3, P)
        xv = U[fitted][:, 2 * v: 2 * v + 2] @ coef  # (M, 2, P), centred and scaled
        pred[fitted, v] = np.swapaxes(xv, -1, -2) * views.scale[v] + centre[fitted, v, None]
    return pred, []


def _fundamental(xa: np.ndarray, xb: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """F with ``xb^T F xa = 0`` from the points (M, 2) finite in both, by OpenCV's RANSAC; and the
    (M,) inlier mask (False where a point is missing)."""
    import cv2

    ok = np.isfinite(xa).all(1) & np.isfinite(xb).all(1)
    F, mask = cv2.findFundamentalMat(xa[ok], xb[ok], cv2.FM_RANSAC, threshold, 0.999)
    inliers = np.zeros(len(ok), bool)
    inliers[np.flatnonzero(ok)[mask.ravel() > 0]] = True
    return F, inliers


def _epipolar_distance(F: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """(M,) distance of ``xb`` to the epipolar line of ``xa`` under ``F`` (pixels)."""
    line = _homogeneous(xa) @ F.T
    return np.abs((_homogeneous(xb) * line).sum(-1)) / np.hypot(line[..., 0], line[..., 1])


def predict_epipolar(W: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """(N, 3, P, 2) -> each view's joints where the epipolar lines of the two other views' joints
    cross, under fundamental matrices fitted to all frames' joints. The notes say how well each
    matrix fits (its RANSAC inliers, and the truth's epipolar distance under it)."""
    N, V, P, _ = W.shape
    F: dict[tuple[int, int], np.ndarray] = {}
    notes = []
    for a in range(V):
        for b in range(a + 1, V):
            xa, xb = W[:, a].reshape(-1, 2), W[:, b].reshape(-1, 2)
            F[a, b], inliers = _fundamental(xa, xb, 1.0)
            F[b, a] = F[a, b].T
            d = _epipolar_distance(F[a, b], truth[:, a].reshape(-1, 2), truth[:, b].reshape(-1, 2))
            found = np.isfinite(xa).all(1) & np.isfinite(xb).all(1)
            notes.append(f"F{a}{b}: RANSAC inliers {inliers[found].mean():.3f} of {found.sum()} joints; the truth's "
                         f"epipolar distance median {np.nanmedian(d):.2f} px, p95 {np.nanpercentile(d, 95):.2f} px")
    pred = np.full_like(W, np.nan)
    for v in range(V):
        a, b = (u for u in range(V) if u != v)
        x = np.cross(_homogeneous(W[:, a]) @ F[a, v].T, _homogeneous(W[:, b]) @ F[b, v].T)  # lines in view v
        pred[:, v] = x[..., :2] / x[..., 2:3]
    return pred, notes


def _triangulate(cameras: list[np.ndarray], points: list[np.ndarray]) -> np.ndarray:
    """(M, 4) homogeneous points from their (M, 2) images under the (3, 4) cameras (linear DLT)."""
    A = np.stack([row for P, x in zip(cameras, points, strict=True)
                  for row in (x[:, :1] * P[2] - P[0], x[:, 1:2] * P[2] - P[1])], 1)  # (M, 2k, 4)
    return np.linalg.svd(A)[2][:, -1]


def _resect(X: np.ndarray, x: np.ndarray, rounds: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(3, 4) camera that images the homogeneous points X (M, 4) at x (M, 2), by a DLT reweighted
    ``rounds`` times so that points far from it (beyond 2.5 median residuals) weigh less; and the
    (M,) residuals of the last fit."""
    A = np.zeros((2 * len(x), 12))
    A[0::2, 0:4], A[0::2, 8:12] = X, -x[:, :1] * X
    A[1::2, 4:8], A[1::2, 8:12] = X, -x[:, 1:2] * X
    w = np.ones(len(x))
    for _ in range(rounds):
        P = np.linalg.svd(A * np.repeat(w, 2)[:, None])[2][-1].reshape(3, 4)
        proj = X @ P.T
        res = np.linalg.norm(proj[:, :2] / proj[:, 2:3] - x, axis=1)
        w = 1 / np.maximum(1, res / (2.5 * np.median(res)))
    return P, res


def predict_projective(W: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """(N, 3, P, 2) -> each view's joints triangulated from the two other views and projected,
    under a projective reconstruction of the three cameras from all frames' joints."""
    N, V, P, _ = W.shape
    x = [W[:, v].reshape(-1, 2) for v in range(V)]
    everywhere = np.all([np.isfinite(xv).all(1) for xv in x], 0)
    T = []  # Hartley normalisation: centroid at 0, mean distance sqrt(2)
    for xv in x:
        m = xv[everywhere].mean(0)
        s = np.sqrt(2) / np.linalg.norm(xv[everywhere] - m, axis=1).mean()
        T.append(np.array([[s, 0, -s * m[0]], [0, s, -s * m[1]], [0, 0, 1]]))
    xn = [(_homogeneous(xv) @ t.T)[:, :2] for xv, t in zip(x, T, strict=True)]
    F, inliers = _fundamental(np.where(everywhere[:, None], xn[0], np.nan), xn[1], 1.0 * T[0][0, 0])
    e2 = np.linalg.svd(F.T)[2][-1]  # the epipole in view 2: F^T e2 = 0
    e2x = np.array([[0, -e2[2], e2[1]], [e2[2], 0, -e2[0]], [-e2[1], e2[0], 0]])
    cameras = [np.c_[np.eye(3), np.zeros(3)], np.c_[e2x @ F, e2]]
    P3, res = _resect(_triangulate(cameras, [xn[0][inliers], xn[1][inliers]]), xn[2][inliers])
    cameras.append(P3)
    notes = [f"projective: F01 RANSAC inliers {inliers[everywhere].mean():.3f}; P3's resection residual median "
             f"{np.median(res) / T[2][0, 0]:.2f} px (view 2)"]
    pred = np.full_like(W, np.nan)
    for v in range(V):
        a, b = (u for u in range(V) if u != v)
        both = np.isfinite(xn[a]).all(1) & np.isfinite(xn[b]).all(1)
        proj = _triangulate([cameras[a], cameras[b]], [xn[a][both], xn[b][both]]) @ cameras[v].T
        out = np.full((len(both), 2), np.nan)
        out[both] = proj[:, :2] / proj[:, 2:3]
        pred[:, v] = (_homogeneous(out) @ np.linalg.inv(T[v]).T)[:, :2].reshape(N, P, 2)
    return pred, notes


def load(run: Path, scene: Path, iteration: int) -> dict[str, np.ndarray]:
    """The iteration's detections (W, peak) and the scene's truth (truth, diag, visible), float64."""
    from mbw.boxes import box_diagonal
    from mbw.io.ground_truth import load_ground_truth

    c = np.load(run / "iterations" / f"iter_{iteration:02d}" / "candidates.npz")
    W = c["W"].astype(np.float64)
    gt = load_ground_truth(scene / "ground_truth.npz")
    truth = np.asarray(gt.W, np.float64)[: len(W)]
    visible = np.ones(W.shape[:-1], bool) if gt.visible is None else np.asarray(gt.visible[: len(W)], bool)
    peak = c["peak"].astype(np.float64) if "peak" in c else np.full(W.shape[:-1], np.nan)
    return {"W": W, "peak": peak, "truth": truth, "diag": box_diagonal(truth), "visible": visible}


def evaluate(name: str, pred: np.ndarray, d: dict[str, np.ndarray], summary: Table, replacing: Table) -> None:
    """Add the method's row to ``summary`` and its rows per tau to ``replacing``."""
    from mbw.metrics import average_precision, pck_auc

    W, truth, diag = d["W"], d["truth"], d["diag"][..., None]
    err_det = np.linalg.norm(W - truth, axis=-1) / diag
    err_pred = np.linalg.norm(pred - truth, axis=-1) / diag
    dis = np.linalg.norm(pred - W, axis=-1) / diag
    vis = np.isfinite(err_det) & np.isfinite(err_pred) & d["visible"]
    wrong = err_det > RIGHT

    def auc(X: np.ndarray) -> float:
        return pck_auc(X.astype(np.float32), truth.astype(np.float32), d["diag"])

    summary.add(name, int(vis.sum()), wrong[vis].mean(), (err_pred[vis & wrong] < RIGHT).mean(),
                (err_pred[vis] < RIGHT).mean(), np.median(err_pred[vis]), np.median(err_det[vis]),
                average_precision(dis[vis], wrong[vis]), average_precision(1 - d["peak"][vis], wrong[vis]), auc(W))
    for tau in TAUS:
        rep = vis & (dis > tau)
        after = np.where(rep[..., None], pred, W)
        err_after = np.linalg.norm(after - truth, axis=-1) / diag
        replacing.add(name, tau, rep[vis].mean(), wrong[rep].mean(), int((rep & wrong & (err_after < RIGHT)).sum()),
                      int((rep & ~wrong & (err_after > RIGHT)).sum()), (err_after[vis] > RIGHT).mean(), auc(after))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True, help="a finished run (its iterations/iter_XX/candidates.npz)")
    p.add_argument("--scene", type=Path, required=True, help="the run's scene folder (its ground_truth.npz)")
    p.add_argument("--iteration", type=int, default=1, help="the detector iteration to read (default 1)")
    add_json_argument(p)
    args = p.parse_args()
    for path in (args.run / "iterations" / f"iter_{args.iteration:02d}" / "candidates.npz",
                 args.scene / "ground_truth.npz"):
        if not path.is_file():
            p.error(f"{path}: no such file")

    d = load(args.run, args.scene, args.iteration)
    report = Report("multiview_prediction", args)
    report.note(f"{args.run} iteration {args.iteration}: {d['W'].shape[0]} frames, {d['W'].shape[1]} views, "
                f"{d['W'].shape[2]} joints")
    methods: dict[str, Callable[[], tuple[np.ndarray, list[str]]]] = {"affine": lambda: predict_affine(d["W"])}
    if d["W"].shape[1] == 3:
        methods["epipolar transfer"] = lambda: predict_epipolar(d["W"], d["truth"])
        methods["projective"] = lambda: predict_projective(d["W"])
    else:
        report.note("epipolar transfer and projective: skipped (they take exactly 3 views)")
    share = ".1%"
    summary = report.table(["method", "joints", "wrong", "pred. right (of wrong)", "pred. right (of all)",
                            "median err pred.", "median err det.", "AP disagreement", "AP 1 - peak",
                            "PCK AUC (det.)"],
                           title="Each view's joint predicted from the other views (errors in box diagonals)",
                           formats={"wrong": share, "pred. right (of wrong)": share, "pred. right (of all)": share,
                                    "median err pred.": ".4f", "median err det.": ".4f", "PCK AUC (det.)": ".4f"})
    replacing = report.table(["method", "tau", "replaced", "wrong among replaced", "fixed", "broken", "wrong after",
                              "PCK AUC after"],
                             title="Replacing the detections that disagree with their prediction by more than tau",
                             formats={"tau": ".2f", "replaced": share, "wrong among replaced": share,
                                      "wrong after": share, "PCK AUC after": ".4f"})
    for name, predict in methods.items():
        pred, notes = predict()
        for n in notes:
            report.note(n)
        evaluate(name, pred, d, summary, replacing)
    print("\n" + summary.markdown() + "\n\n" + replacing.markdown())
    report.write(args.json)


if __name__ == "__main__":
    main()

"""The final labels' trust flag against the truth: how many joints it trusts and how many of those
are right, as the run decided and with the likelihood threshold of
:func:`mbw.bootstrap.select.final_trust` (``select.trust_likelihood``) at other values.

For each finished run on a synthetic scene, the last iteration's labels: the share of the visible,
non-manual joints that are trusted ("trusted") and the share of those within 5% of the true box
diagonal of the truth ("precision"); the issue's target is 85% trusted at precision 0.95. The
run's own flag comes first, then ``final_trust`` of those labels at each ``--thresholds`` value (0
leaves the run's own). A run made before ``trust_likelihood`` carries the prior's decisions; one
made since carries its ``trust_likelihood`` flag, and a lower threshold than its own cannot bring
back the decisions it replaced.

    python -m benchmarks.trust --runs RUN... --scenes SCENE... [--thresholds 0.6 0.7 0.8] [--json PATH]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from benchmarks.table import Report, add_json_argument


def trust_rows(run: Path, scene: Path, thresholds: list[float]) -> list[dict]:
    """One row per flag: the run's own and ``final_trust`` at each threshold."""
    from mbw.bootstrap.select import final_trust
    from mbw.boxes import box_diagonal
    from mbw.io.ground_truth import load_ground_truth
    from mbw.labels import LabelSet

    last = sorted((run / "iterations").glob("iter_*"))[-1]
    labels = LabelSet.load(last / "labels.npz")
    gt = load_ground_truth(scene / "ground_truth.npz")
    W_gt = np.asarray(gt.W[: labels.num_frames], np.float64)
    err = np.linalg.norm(labels.W - W_gt, axis=-1) / box_diagonal(W_gt)[..., None]
    judged = ~labels.manual[..., None] & labels.mask & np.isfinite(err)
    if getattr(gt, "visible", None) is not None:
        judged &= np.asarray(gt.visible[: labels.num_frames], bool)
    right = err <= 0.05
    rows = []
    for name, flagged in [("the run's own", labels), *((f"trust_likelihood {t:g}", final_trust(labels, t))
                                                       for t in thresholds)]:
        trusted = flagged.trusted & judged
        rows.append({"run": run.name, "iteration": last.name, "flag": name,
                     "trusted": float(trusted.sum() / max(1, judged.sum())),
                     "precision": float((trusted & right).sum() / max(1, trusted.sum())),
                     "wrong among untrusted": float((judged & ~trusted & ~right).sum()
                                                    / max(1, (judged & ~trusted).sum()))})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="finished runs on synthetic scenes")
    p.add_argument("--scenes", type=Path, nargs="+", required=True, help="each run's scene folder")
    p.add_argument("--thresholds", type=float, nargs="*", default=[0.6, 0.7, 0.75, 0.8])
    add_json_argument(p)
    args = p.parse_args()
    if len(args.runs) != len(args.scenes):
        p.error("give one --scenes folder per run")
    report = Report("trust", args)
    table = report.table(["run", "iteration", "flag", "trusted", "precision", "wrong among untrusted"],
                         stream=True)
    for run, scene in zip(args.runs, args.scenes, strict=True):
        for row in trust_rows(run, scene, args.thresholds):
            table.add(**row)
    report.write(args.json)


if __name__ == "__main__":
    main()

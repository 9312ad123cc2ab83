"""``mbw track``: round trip on a tiny generated MBW-Zoo folder; input untouched; clear errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from mbw.cli import main
from mbw.io.zoo import make_frames, read_view, save_zoo

N, P, H, W = 12, 4, 72, 96


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture()
def zoo_dir(tmp_path: Path) -> tuple[Path, np.ndarray]:
    """2 views of a textured image shifting 1 px/frame right (view 1) and down (view 2)."""
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.random((H + 40, W + 40, 3)).astype(np.float32), (0, 0), 1.5)
    tex = ((tex - tex.min()) / np.ptp(tex) * 255).astype(np.uint8)
    root = tmp_path / "in"
    p0 = rng.uniform([25, 20], [60, 45], (P, 2))
    gt = np.zeros((N, 2, P, 2))
    for v, (vx, vy) in enumerate([(1.0, 0.0), (0.0, 1.0)]):
        d = root / "images" / f"CAM_{v + 1}"
        d.mkdir(parents=True)
        for i in range(N):
            img = tex[20 - int(vy * i) : 20 - int(vy * i) + H, 20 - int(vx * i) : 20 - int(vx * i) + W]
            cv2.imwrite(str(d / f"{i:04d}.png"), cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR))
            gt[i, v] = p0 + [vx * i, vy * i]
    W_gt = np.full_like(gt, np.nan)
    W_gt[[0, N - 1]] = gt[[0, N - 1]]
    frames = make_frames(W_gt)
    for view in frames:
        for i, f in enumerate(view):
            f["S_GT"] = np.full((P, 3), float(i))  # an unrelated key that must pass through
    save_zoo(root / "annot", ["CAM_1", "CAM_2"], frames)
    return root, gt


def test_track_round_trip_writes_predictions_confidence_and_boxes(zoo_dir, tmp_path):
    root, gt = zoo_dir
    before = _tree_digest(root)
    out = tmp_path / "out"
    assert main(["track", "--input", str(root), "--output", str(out), "--no-progress"]) == 0
    assert _tree_digest(root) == before  # input untouched
    for v in range(2):
        frames = read_view(out / "annot" / f"CAM_{v + 1}.pkl")
        assert len(frames) == N
        pred = np.stack([f["W_Predictions"] for f in frames])
        assert np.abs(pred - gt[:, v]).max() < 0.5
        assert all(f["confidence"] is True for f in frames)
        box = np.stack([f["BBox"] for f in frames])
        assert (box[:, 0] <= pred[..., 0].min(-1)).all() and (box[:, 2] >= pred[..., 0].max(-1)).all()
        assert (box[:, 2] <= W).all() and (box[:, 3] <= H).all()
        assert all(np.array_equal(f["S_GT"], np.full((P, 3), float(i))) for i, f in enumerate(frames))
        np.testing.assert_array_equal(frames[0]["W_GT"], gt[0, v])
        assert np.isnan(frames[5]["W_GT"]).all()


def test_track_errors_are_one_line_with_exit_code_2(zoo_dir, tmp_path, capsys):
    root, _ = zoo_dir
    assert main(["track", "--input", str(root), "--output", str(root / "sub")]) == 2
    assert "must not be inside the input folder" in capsys.readouterr().err
    missing = tmp_path / "raft.pth"
    args = ["track", "--input", str(root), "--output", str(tmp_path / "o"), "--backend", "raft"]
    assert main([*args, "--weights", str(missing)]) == 2
    err = capsys.readouterr().err
    assert "raft.pth: RAFT weights file not found" in err and err.count("\n") == 1
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "flow backend 'raft' needs weights" in err and err.count("\n") == 1
    assert main(["track", "--input", str(root), "--output", str(tmp_path / "o"), "--weights", str(missing)]) == 2
    assert "flow weights only apply to RAFT, not to backend 'lk'" in capsys.readouterr().err
    assert main(["track", "--input", str(tmp_path / "nothing"), "--output", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


def test_every_flow_setting_is_reachable_from_the_command_line():
    """``mbw track`` and ``mbw fit`` (``bootstrap.flow``) share one FlowConfig: each field has a flag."""
    import argparse
    import dataclasses

    from mbw.cli import track
    from mbw.tracking import FlowConfig

    parser = argparse.ArgumentParser()
    track.add_arguments(parser)
    defaults = track.flow_config(parser.parse_args(["--input", "a", "--output", "b"]))
    assert defaults == dataclasses.replace(FlowConfig(), cache=False)  # no --cache-dir: no cache
    changed = {"backend": "raft_small", "fb_threshold": 0.5, "min_ncc": 0.9, "ncc_radius": 5, "max_distance": 8,
               "merge": "blend", "agree": 0.05, "drift": None, "drift_gate": 0.1, "batch_size": 3,
               "cache": True, "weights": "raft.pth"}
    assert set(changed) == {f.name for f in dataclasses.fields(FlowConfig)}
    argv = ["--input", "a", "--output", "b", "--backend", "raft_small", "--fb-threshold", "0.5", "--min-ncc", "0.9",
            "--ncc-radius", "5", "--max-distance", "8", "--merge", "blend", "--agree", "0.05", "--drift", "none",
            "--drift-gate", "0.1", "--batch-size", "3", "--cache-dir", "c", "--weights", "raft.pth"]
    assert track.flow_config(parser.parse_args(argv)) == FlowConfig(**changed)

"""Tests of ``mbw lift``: round trip on a tiny synthetic MBW-Zoo folder, the DeepLabCut
input path, and bad input (exit code 2, one line on stderr, nothing written)."""

from __future__ import annotations

import hashlib
import pickle
from pathlib import Path

import numpy as np
import pytest

from mbw.cli import main
from mbw.io.zoo import make_frames, read_view, save_zoo

STEPS = ["--max-steps", "120"]


def _scene(frames: int = 60, views: int = 2, joints: int = 8, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(joints, 3))
    basis = rng.normal(size=(joints, 3)) * 0.4
    S = base + np.sin(np.linspace(0, 6, frames))[:, None, None] * basis
    Ws = []
    for _ in range(views):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        Ws.append(80 * S @ q[:2].T + 250)
    return np.stack(Ws, 1).astype(np.float32)


def _write(tmp_path: Path, W: np.ndarray, trusted_frames, name: str = "in") -> Path:
    W_gt = np.full_like(W, np.nan)
    W_gt[trusted_frames] = W[trusted_frames]
    frames = make_frames(W_gt, W_pred=W)
    for v in frames:
        for f in v:
            f["S_GT"] = np.zeros((W.shape[2], 3))
    d = tmp_path / name
    save_zoo(d, [f"CAM_{k + 1}" for k in range(W.shape[1])], frames)
    return d


def _hashes(d: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir())}


def _fails(capsys, argv: list[str], out: Path, match: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mbw: error:") and match in err[0], err
    assert not out.exists()


def test_lift_round_trip(tmp_path: Path, capsys) -> None:
    W = _scene()
    W[7, 1, 3] = np.nan  # a missing joint does not drop the sample
    W[20, 0, 2] += 60.0  # a gross outlier
    d = _write(tmp_path, W, [0, 10, 20 - 1, 30, 40, 50])
    before = _hashes(d)
    out = tmp_path / "out"
    assert main(["lift", "--input", str(d), "--output", str(out), *STEPS]) == 0
    printed = capsys.readouterr()
    assert "accepted" in printed.out
    assert "prior:" in printed.err and "step" in printed.err  # the training's progress bar
    assert _hashes(d) == before
    for k in (1, 2):
        src, dst = read_view(d / f"CAM_{k}.pkl"), read_view(out / f"CAM_{k}.pkl")
        assert len(src) == len(dst) == W.shape[0]
        for a, b in zip(src, dst, strict=True):
            for key, value in a.items():
                np.testing.assert_array_equal(b[key], value)
            assert np.asarray(b["S_Pred"]).shape == (8, 3) and np.isfinite(b["S_Pred"]).all()
            assert np.asarray(b["W_Reprojected"]).shape == (8, 2)
            assert np.asarray(b["W_Denoised"]).shape == (8, 2)
            # W_Reprojected is S_Pred through the written camera, for every joint
            R, sc, t = np.asarray(b["Camera_R"]), b["Camera_s"], np.asarray(b["Camera_t"])
            assert R.shape == (2, 3) and isinstance(sc, float) and t.shape == (2,)
            np.testing.assert_allclose(R @ R.T, np.eye(2), atol=1e-4)
            np.testing.assert_allclose(sc * np.asarray(b["S_Pred"]) @ R.T + t, b["W_Reprojected"], atol=1e-2)
            assert isinstance(b["uncertainty"], float) and isinstance(b["confidence"], bool)
            assert np.asarray(b["BBox"]).shape == (4,)
    cam1 = read_view(out / "CAM_1.pkl")
    assert cam1[0]["confidence"]  # trusted
    assert not cam1[20]["confidence"] and cam1[20]["uncertainty"] > cam1[21]["uncertainty"]
    # the outlier joint is replaced in W_Denoised; W_Reprojected never keeps candidates
    assert np.abs(cam1[20]["W_Denoised"][2] - W[20, 0, 2]).max() > 20
    kept = [np.abs(np.asarray(f["W_Denoised"]) - W[i, 0]).max() < 1e-3 for i, f in enumerate(cam1)]
    same = [np.abs(np.asarray(f["W_Reprojected"]) - W[i, 0]).max() < 1e-3 for i, f in enumerate(cam1)]
    assert sum(kept) > 10 and sum(same) == 0
    assert np.isfinite(read_view(out / "CAM_2.pkl")[7]["uncertainty"])


def test_lift_dlc_input(tmp_path: Path) -> None:
    from mbw.io.dlc import write_dlc_csv

    W = _scene(frames=40)
    names = [f"j{i}" for i in range(W.shape[2])]
    csvs = []
    for v in range(2):
        p = tmp_path / f"view{v}.csv"
        write_dlc_csv(p, W[:, v], None, names)
        csvs.append(str(p))
    tf = tmp_path / "trusted.txt"
    tf.write_text("0, 8\n16 24 32\n")
    out = tmp_path / "out"
    assert main(["lift", "--dlc", *csvs, "--trusted-frames", str(tf), "--output", str(out), *STEPS,
                 "--prior-set", "training.patience=30", "model.bottleneck=6"]) == 0
    frames = read_view(out / "CAM_2.pkl")
    assert len(frames) == 40 and np.isfinite(frames[8]["W_GT"]).all() and np.isnan(frames[9]["W_GT"]).all()


def test_too_few_trusted_frames(tmp_path: Path, capsys) -> None:
    d = _write(tmp_path, _scene(), [0, 10])
    _fails(
        capsys,
        ["lift", "--input", str(d), "--output", str(tmp_path / "o")],
        tmp_path / "o",
        "only 2 trusted frame(s); the shape prior needs at least 3",
    )


def test_bad_prior_setting(tmp_path: Path, capsys) -> None:
    d = _write(tmp_path, _scene(), [0, 10, 20, 30])
    _fails(capsys, ["lift", "--input", str(d), "--output", str(tmp_path / "o"), "--prior-set", "model.depth=3"],
           tmp_path / "o", "--prior-set: prior setting 'model.depth=3': unknown setting 'model.depth'")


def test_joint_counts_differ(tmp_path: Path, capsys) -> None:
    d = _write(tmp_path, _scene(), [0, 10, 20, 30])
    frames = read_view(d / "CAM_2.pkl")
    for f in frames:
        f["W_GT"], f["W_Predictions"] = f["W_GT"][:5], f["W_Predictions"][:5]
    (d / "CAM_2.pkl").write_bytes(pickle.dumps(frames))
    _fails(capsys, ["lift", "--input", str(d), "--output", str(tmp_path / "o")], tmp_path / "o", "joints")


def test_all_nan_view(tmp_path: Path, capsys) -> None:
    W = _scene()
    W[:, 1] = np.nan
    d = _write(tmp_path, W, [0, 10, 20, 30])
    _fails(capsys, ["lift", "--input", str(d), "--output", str(tmp_path / "o")], tmp_path / "o", "CAM_2.pkl")


def test_unsafe_pickle(tmp_path: Path, capsys) -> None:
    d = _write(tmp_path, _scene(), [0, 10, 20, 30])

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    (d / "CAM_1.pkl").write_bytes(pickle.dumps([Evil()]))
    _fails(
        capsys,
        ["lift", "--input", str(d), "--output", str(tmp_path / "o")],
        tmp_path / "o",
        "refusing to load",
    )


def test_output_must_differ_from_input(tmp_path: Path, capsys) -> None:
    d = _write(tmp_path, _scene(), [0, 10, 20, 30])
    before = _hashes(d)
    assert main(["lift", "--input", str(d), "--output", str(d)]) == 2
    assert "the output folder must not be inside the input folder" in capsys.readouterr().err
    assert _hashes(d) == before


@pytest.mark.parametrize("argv", [["--output", "o"], ["--dlc", "a.csv", "--output", "o"]])
def test_missing_arguments(tmp_path: Path, capsys, argv: list[str], monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["lift", *argv]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_save_prior_not_into_input(tmp_path: Path, capsys) -> None:
    d = _write(tmp_path, _scene(), [0, 10, 20, 30])
    before = _hashes(d)
    argv = ["lift", "--input", str(d), "--output", str(tmp_path / "o"), "--save-prior", str(d / "p.pt")]
    _fails(capsys, argv, tmp_path / "o", "the prior file (--save-prior) must not be inside the input folder")
    assert _hashes(d) == before


def test_dlc_predictions_without_trusted_frames_trust_their_likelihood(tmp_path: Path, capsys) -> None:
    """Network outputs alone (--dlc without --trusted-frames): the samples whose every joint is
    at least --trust-likelihood likely are the trusted ones, and one line says how many."""
    from mbw.io.dlc import write_dlc_csv

    W = _scene(frames=40)
    lik = np.full(W.shape[:3], 0.99, np.float32)
    lik[::3, :, 0] = 0.5  # every third frame has an unsure joint in both views
    names = [f"j{i}" for i in range(W.shape[2])]
    csvs = []
    for v in range(2):
        csvs.append(str(tmp_path / f"cam{v + 1}DLC_resnet50_x.csv"))
        write_dlc_csv(csvs[-1], W[:, v], lik[:, v], names)
    out = tmp_path / "out"
    assert main(["lift", "--dlc", *csvs, "--output", str(out), *STEPS, "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "prior:" not in err  # --no-progress: the note is all there is
    assert "trusting the 52 of 80 samples whose every joint has likelihood >= 0.95" in err, err
    frames = read_view(out / "CAM_1.pkl")
    assert np.isnan(frames[0]["W_GT"]).all() and np.isfinite(frames[1]["W_GT"]).all()

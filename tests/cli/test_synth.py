"""``mbw synth``: writes the MBW-Zoo layout that the readers load; bad arguments exit with 2."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.cli import main


def test_synth_writes_a_readable_scene(tmp_path, capsys) -> None:
    out = tmp_path / "demo"
    rc = main(["synth", "--out", str(out), "--views", "3", "--frames", "12", "--size", "64x48",
               "--seed", "5", "--label-fraction", "0.2"])
    assert rc == 0
    line = capsys.readouterr().out.strip()
    assert str(out) in line and "2 manual frames" in line
    for k in (1, 2, 3):
        assert len(list((out / "images" / f"CAM_{k}").glob("*.jpg"))) == 12
        assert (out / "annot" / f"CAM_{k}.pkl").is_file()
    with np.load(out / "ground_truth.npz") as gt:
        assert gt["W"].shape == (12, 3, 20, 2) and gt["K"].shape == (3, 3, 3)
        assert gt["R"].shape == (12, 3, 3, 3) and gt["visible"].shape == (12, 3, 20)
    from mbw.io.zoo import load_zoo
    from mbw.skeleton import Skeleton

    sk = Skeleton.load(out / "skeleton.json")
    zoo = load_zoo(out / "annot", skeleton=sk)
    assert zoo.W_gt.shape == (12, 3, 20, 2)
    assert zoo.manual.sum() == 2 * 3
    from mbw.sequence import MultiViewSequence

    seq = MultiViewSequence.from_folder(out / "images")
    assert seq.num_views == 3 and seq.num_frames == 12
    assert seq.frame(1, 4).shape == (48, 64, 3)


def test_synth_human(tmp_path, capsys) -> None:
    out = tmp_path / "person"
    rc = main(["synth", "--out", str(out), "--category", "human", "--views", "2", "--frames", "4",
               "--size", "64x48", "--label-fraction", "0.5"])
    assert rc == 0
    assert "human, 2 views x 4 frames" in capsys.readouterr().out
    from mbw.skeleton import Skeleton

    assert Skeleton.load(out / "skeleton.json").names[:2] == ("hip", "right_hip")
    with np.load(out / "ground_truth.npz") as gt:
        assert gt["S"].shape == (4, 17, 3) and gt["S"][..., 2].max() > 500  # millimetres
        assert gt["dist"].shape == (2, 5) and np.abs(gt["dist"][:, 0]).min() > 0


@pytest.mark.parametrize("bad", [["--category", "fish"], ["--cameras", "drone"],
                                 ["--views", "0"], ["--views", "9"], ["--size", "64by48"],
                                 ["--size", "8x8"], ["--frames", "1"], ["--label-fraction", "0"],
                                 ["--seed", "x"]])
def test_bad_arguments_exit_2(tmp_path, bad, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["synth", "--out", str(tmp_path / "x"), *bad])
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_refuses_a_foreign_folder(tmp_path, capsys) -> None:
    (tmp_path / "data.csv").write_text("a,b\n")
    rc = main(["synth", "--out", str(tmp_path), "--frames", "4", "--size", "32x32"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("mbw: error:") and str(tmp_path) in err and "not empty" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.csv"]

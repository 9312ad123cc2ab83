"""Reading a run for review: joint status, frames to label, the command that goes on."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.label.review import continue_command, load_run
from mbw.labels import JointState


def test_load_run(run_dir) -> None:
    res = load_run(run_dir, ["CAM_1", "CAM_2"], 40, 20)
    assert res.W.shape == (40, 2, 20, 2)
    assert (~res.accepted).sum() == 5 and not res.accepted[10:15, 1].any()
    assert (res.status[10:15, 1] == JointState.REJECTED).all()
    assert res.status[20, 0, 3] == JointState.CORRECTED and res.status[20, 0, 2] == JointState.ACCEPTED
    assert [r["frame"] for r in res.rows] and 10 <= res.rows[0]["frame"] <= 14 and res.rows[0]["views"] == [1]
    f = res.frame(12)
    assert f["status"][1][0] == "rejected" and f["accepted"] == [True, False]
    assert np.isclose(f["uncertainty"][1], 0.2)


def test_run_of_another_recording_is_refused(run_dir) -> None:
    with pytest.raises(InputError, match="frames"):
        load_run(run_dir, ["CAM_1", "CAM_2"], 41, 20)
    with pytest.raises(InputError, match="views"):
        load_run(run_dir, ["CAM_1", "CAM_3"], 40, 20)
    with pytest.raises(InputError, match="joints"):
        load_run(run_dir, ["CAM_1", "CAM_2"], 40, 12)
    with pytest.raises(InputError, match="not found"):
        load_run(run_dir / "nope", ["CAM_1", "CAM_2"], 40, 20)


def test_continue_command(run_dir, root) -> None:
    cmd = continue_command(root, run_dir)
    assert cmd.startswith("python -m mbw fit --config ")
    assert f"--data.root {root}" in cmd and f"--trainer.default_root_dir {run_dir}-2" in cmd
    (run_dir / "lightning_logs" / "version_0").mkdir(parents=True)
    (run_dir / "lightning_logs" / "version_0" / "config.yaml").write_text("trainer: {}\n")
    assert "lightning_logs/version_0/config.yaml" in continue_command(root, run_dir)


def test_a_run_without_its_per_joint_decisions_is_refused(run_dir) -> None:
    import shutil

    shutil.rmtree(run_dir / "iterations")
    with pytest.raises(InputError, match="iterations: no iteration's labels.npz"):
        load_run(run_dir, ["CAM_1", "CAM_2"], 40, 20)

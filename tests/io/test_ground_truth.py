"""The one ground-truth reader: arrays, cameras to projection matrices, truncation, bad files."""

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.io.ground_truth import load_ground_truth


def test_reads_arrays_and_builds_projections(tmp_path) -> None:
    rng = np.random.default_rng(0)
    W, S = rng.normal(size=(5, 2, 3, 2)), rng.normal(size=(5, 3, 3))
    K = np.stack([np.eye(3)] * 2)
    R = np.tile(np.eye(3), (5, 2, 1, 1))
    t = rng.normal(size=(5, 2, 3))
    np.savez(tmp_path / "ground_truth.npz", W=W, S=S, K=K, R=R, t=t, manual_frames=np.array([0, 3]))
    gt = load_ground_truth(tmp_path, num_frames=4)  # a folder holding the file works too
    assert gt.W.shape == (4, 2, 3, 2) and gt.S.shape == (4, 3, 3) and gt.visible is None
    np.testing.assert_allclose(gt.proj[2, 1], np.concatenate([np.eye(3), t[2, 1, :, None]], 1))
    assert gt.arrays["manual_frames"].tolist() == [0, 3]


@pytest.mark.parametrize(("content", "message"), [(None, "file not found"), (b"junk", "not a readable"),
                                                  ("noW", "needs an array 'W'")])
def test_bad_files_are_one_line_naming_the_file(tmp_path, content, message) -> None:
    path = tmp_path / "gt.npz"
    if content == "noW":
        np.savez(path, S=np.zeros((2, 3, 3)))
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError, match=message) as exc:
        load_ground_truth(path)
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)


def test_3d_ground_truth_from_a_csv_in_the_runs_joint_order(tmp_path):
    from mbw.io.csv3d import write_csv3d
    from mbw.io.ground_truth import load_ground_truth_3d

    S = np.arange(2 * 3 * 3, dtype=np.float32).reshape(2, 3, 3)
    write_csv3d(tmp_path / "gt.csv", S, ["b", "c", "a"])
    np.testing.assert_array_equal(load_ground_truth_3d(tmp_path / "gt.csv"), S)
    np.testing.assert_array_equal(load_ground_truth_3d(tmp_path / "gt.csv", ["a", "b", "c"]), S[:, [2, 0, 1]])
    with pytest.raises(InputError, match="are not the run's joints a, b, d"):
        load_ground_truth_3d(tmp_path / "gt.csv", ["a", "b", "d"])
    with pytest.raises(InputError, match="file not found"):
        load_ground_truth_3d(tmp_path / "none.csv")

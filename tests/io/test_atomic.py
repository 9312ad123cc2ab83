"""Atomic writes: all-or-nothing, and the files get the mode a plain write would give them; nothing
is written into an input folder."""

import os
import stat

import pytest

from mbw.io.atomic import atomic_path, atomic_paths, write_text_atomic


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask():
    def set_(mask: int) -> None:
        os.umask(mask)

    old = os.umask(0o022)
    os.umask(old)
    yield set_
    os.umask(old)


@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_new_files_follow_the_umask(tmp_path, umask, mask, mode) -> None:
    umask(mask)
    write_text_atomic(tmp_path / "a.txt", "x")
    with atomic_paths([tmp_path / "b.npz", tmp_path / "c.json"]) as (b, c):
        b.write_bytes(b"1")
        c.write_bytes(b"2")
    assert [_mode(tmp_path / n) for n in ("a.txt", "b.npz", "c.json")] == [mode] * 3


def test_a_replaced_file_keeps_its_mode(tmp_path, umask) -> None:
    umask(0o077)
    target = tmp_path / "labels.csv"
    target.write_text("old")
    target.chmod(0o640)
    write_text_atomic(target, "new")
    assert target.read_text() == "new" and _mode(target) == 0o640


def test_a_failed_write_leaves_the_target_and_no_temporary(tmp_path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_synth_outputs_are_readable_by_the_group_under_umask_022(tmp_path, umask) -> None:
    """What a collaborator on a shared server sees: labels that follow the umask (was 0600)."""
    from mbw.synth import generate_scene, write_scene

    umask(0o022)
    out = tmp_path / "scene"
    write_scene(generate_scene(views=2, frames=4, size=(48, 36), seed=0, label_fraction=0.5), out, progress=False)
    files = [p for p in out.rglob("*") if p.is_file()]
    assert files and {_mode(p) for p in files} == {0o644}
    assert {_mode(p) for p in [out, *out.rglob("*")] if p.is_dir()} == {0o755}


def test_check_outside_refuses_the_input_folder_and_what_is_below_it(tmp_path) -> None:
    from mbw.errors import InputError
    from mbw.io.atomic import check_outside

    inp = tmp_path / "in"
    (inp / "sub").mkdir(parents=True)
    for bad in (inp, inp / "sub" / "out", tmp_path / "x" / ".." / "in" / "new"):
        with pytest.raises(InputError, match="the output folder must not be inside the input folder"):
            check_outside(bad, inp)
    check_outside(tmp_path / "in-2", inp)  # a sibling whose name starts the same is outside
    check_outside(tmp_path, inp)
    with pytest.raises(InputError, match=r"^.*p\.pt: the prior must not be inside"):
        check_outside(inp / "p.pt", inp, "the prior")

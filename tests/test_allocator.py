"""Tests for mbw.allocator: freed blocks of a training step's size stay with the process."""

from __future__ import annotations

import ctypes
import ctypes.util
import subprocess
import sys

import pytest

from mbw import allocator, cli

glibc = pytest.mark.skipif(
    not sys.platform.startswith("linux") or not hasattr(ctypes.CDLL(ctypes.util.find_library("c")), "mallinfo2"),
    reason="needs glibc >= 2.33 (mallinfo2)",
)

# A fresh process mallocs 8 MiB and reports the bytes glibc holds in mmap'ed blocks (mallinfo2's
# hblkhd) before and after: mmap'ed blocks are what goes back to the system at every free.
_PROBE = """
import ctypes, ctypes.util, sys
class Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL(ctypes.util.find_library("c"))
libc.mallinfo2.restype = Info
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
if sys.argv[1] == "keep":
    from mbw.allocator import keep_freed_memory
    assert keep_freed_memory()
before = libc.mallinfo2().hblkhd
p = libc.malloc(8 << 20)
print(libc.mallinfo2().hblkhd - before)
"""


def _mapped_bytes(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, check=True)
    return int(out.stdout)


@glibc
def test_blocks_come_from_the_heap_once_set() -> None:
    assert _mapped_bytes("default") >= 8 << 20  # glibc's default: a block this size is mmap'ed
    assert _mapped_bytes("keep") == 0


@pytest.mark.parametrize(
    "name, value",
    [("GLIBC_TUNABLES", "glibc.malloc.trim_threshold=100000"), ("MALLOC_MMAP_THRESHOLD_", "65536"),
     ("MALLOC_TRIM_THRESHOLD_", "0")],
)
def test_the_users_own_settings_stay(monkeypatch: pytest.MonkeyPatch, name: str, value: str) -> None:
    monkeypatch.setenv(name, value)
    assert not allocator.keep_freed_memory()


def test_off_linux_nothing_is_done(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(allocator.sys, "platform", "darwin")
    assert not allocator.keep_freed_memory()


def test_the_commands_that_train_set_it(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
                                        tmp_path) -> None:
    calls: list[int] = []
    monkeypatch.setattr(cli, "keep_freed_memory", lambda: calls.append(1) or True)
    assert cli.main([]) == 0  # no command: the help
    assert cli.main(["export", str(tmp_path / "missing"), "--format", "slp", "--out", str(tmp_path / "x")]) == 2
    assert calls == []  # the other commands leave the allocator alone
    assert cli.main(["lift", "--input", str(tmp_path / "missing"), "--output", str(tmp_path / "out")]) == 2
    assert calls == [1]  # set before the input is read

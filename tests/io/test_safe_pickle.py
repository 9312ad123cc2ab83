"""Tests for the restricted unpickler (mbw.io.safe_pickle): benign data loads, payloads never run."""

from __future__ import annotations

import builtins
import collections
import io
import os
import pickle
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError, UnsafePickleError
from mbw.io.safe_pickle import safe_load, safe_loads


def _benign() -> object:
    return [
        {
            "W_GT": np.arange(6, dtype=np.float64).reshape(3, 2),
            "f32": np.full((2, 2), np.nan, np.float32),
            "i64": np.arange(3),
            "mask": np.array([True, False]),
            "strings": np.array(["a", "bc"]),
            "objects": np.array(["x", 1, None], dtype=object),
            "scalar": np.float32(1.5),
            "int_scalar": np.int64(7),
            "bool_scalar": np.bool_(True),
            "empty": np.zeros((0, 2)),
            "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
            "structured": np.zeros(2, dtype=[("x", "f4"), ("n", "i2")]),
            "confidence": True,
        },
        (1, 2.5, "s", b"bytes", None),
        {1, 2},
        frozenset({3}),
        bytearray(b"ab"),
        complex(1, 2),
        slice(1, 5, 2),
        collections.OrderedDict(a=1),
    ]


def _equal(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray):
        nan_ok = a.dtype.kind == "f"
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=nan_ok)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        same_len = type(a) is type(b) and len(a) == len(b)
        return same_len and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_benign_data_loads_under_every_protocol(protocol: int) -> None:
    obj = _benign()
    assert _equal(safe_loads(pickle.dumps(obj, protocol=protocol)), obj)


def test_safe_load_file_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps([{"a": np.ones(2)}]))
    assert np.array_equal(safe_load(path)[0]["a"], np.ones(2))
    with pytest.raises(InputError, match="file not found"):
        safe_load(tmp_path / "missing.pkl")
    path.write_bytes(b"\x80\x04garbage")
    with pytest.raises(InputError) as e:
        safe_load(path)
    assert str(path) in str(e.value) and "not a readable pickle" in str(e.value)
    assert not isinstance(e.value, UnsafePickleError)
    with pytest.raises(InputError, match="cannot read"):
        safe_load(tmp_path)  # a folder


class _Reduce:
    """Pickles as ``func(*args)``: what a hostile pickle does."""

    def __init__(self, func: object, *args: object) -> None:
        self.func, self.args = func, args

    def __reduce__(self):  # type: ignore[override]
        return (self.func, self.args)


def _payloads(target: Path) -> dict[str, object]:
    return {
        "os.system": _Reduce(os.system, f"touch {target}"),
        "builtins.open": _Reduce(builtins.open, str(target), "w"),
        "builtins.exec": _Reduce(builtins.exec, f"open({str(target)!r}, 'w').close()"),
        "builtins.eval": _Reduce(builtins.eval, f"open({str(target)!r}, 'w')"),
        "subprocess.Popen": _Reduce(subprocess.Popen, ["touch", str(target)]),
        "numpy object array": np.array([_Reduce(os.system, f"touch {target}")], dtype=object),
        "nested in a frame dict": [{"W_GT": np.zeros((2, 2)), "x": [_Reduce(os.system, f"touch {target}")]}],
        "pathlib.Path.touch": _Reduce(Path.touch, target),
    }


@pytest.mark.parametrize("name", list(_payloads(Path("x"))))
@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_hostile_payload_is_refused_and_never_runs(tmp_path: Path, name: str, protocol: int) -> None:
    target = tmp_path / "pwned"
    data = pickle.dumps(_payloads(target)[name], protocol=protocol)
    path = tmp_path / "CAM_1.pkl"
    path.write_bytes(data)
    with pytest.raises(UnsafePickleError) as e:
        safe_load(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(path)) and "refusing to load" in msg
    assert not target.exists()
    # a plain pickle.loads of the same bytes *would* have run it (so the test is meaningful)
    if name == "os.system":
        pickle.loads(data)
        assert target.exists()


def test_persistent_ids_are_refused(tmp_path: Path) -> None:
    buf = io.BytesIO()

    class _P(pickle.Pickler):
        def persistent_id(self, obj: object) -> object:
            return "ext" if obj == "secret" else None

    _P(buf, protocol=2).dump(["secret"])
    with pytest.raises(UnsafePickleError, match="persistent ids"):
        safe_loads(buf.getvalue(), "p.pkl")

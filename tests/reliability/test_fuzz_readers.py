"""Fuzzing the label readers with hypothesis: random bytes, mutated valid files and hostile
pickles either load or raise :class:`mbw.errors.MbwError` (the readers' own error type), never
another exception, and never run code (every hostile payload would create a marker folder).

Readers: :func:`mbw.io.safe_pickle.safe_load`, :func:`mbw.io.zoo.read_view`,
:func:`mbw.io.zoo.load_zoo`, :func:`mbw.io.dlc.read_dlc_csv`, :func:`mbw.io.coco.read_coco`.
"""

from __future__ import annotations

import builtins
import csv
import io
import json
import os
import pickle
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbw.errors import MbwError
from mbw.io.coco import read_coco, write_coco
from mbw.io.dlc import read_dlc_csv, write_dlc_csv
from mbw.io.safe_pickle import safe_load
from mbw.io.zoo import load_zoo, make_frames, read_view
from mbw.skeleton import Skeleton

FUZZ = settings(max_examples=100, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


def _marker(work: Path) -> Path:
    return work / "PAYLOAD_RAN"


def loads_or_mbw_error(fn: Callable[..., Any], *args: Any) -> bool:
    """True when ``fn(*args)`` loads, False when it raises MbwError; anything else propagates."""
    try:
        fn(*args)
    except MbwError as exc:
        assert str(exc).strip() and "\n" not in str(exc), f"not a one-line message: {exc!r}"
        return False
    return True


# -- mutations ---------------------------------------------------------------------------------------


@st.composite
def mutated(draw: st.DrawFn, data: bytes) -> bytes:
    """``data`` after 1-4 random byte-level edits (flip, truncate, insert, delete, duplicate)."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "truncate", "insert", "delete", "duplicate"]))
        pos = draw(st.integers(0, max(0, len(out) - 1)))
        if op == "flip" and out:
            out[pos] ^= draw(st.integers(1, 255))
        elif op == "truncate":
            del out[pos:]
        elif op == "insert":
            out[pos:pos] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete":
            del out[pos:pos + draw(st.integers(1, 32))]
        elif op == "duplicate":
            out[pos:pos] = out[pos:pos + draw(st.integers(1, 32))]
    return bytes(out)


def _frames_strategy() -> st.SearchStrategy[list[dict]]:
    """Valid-looking MBW-Zoo views: W_GT/W_Predictions/BBox/confidence with random sizes."""

    @st.composite
    def build(draw: st.DrawFn) -> list[dict]:
        n, p = draw(st.integers(1, 5)), draw(st.integers(1, 6))
        rng = np.random.default_rng(draw(st.integers(0, 2**16)))
        W = rng.uniform(-5, 100, (n, 1, p, 2))
        W[rng.random((n, 1, p)) < 0.3] = np.nan
        return make_frames(W, W_pred=W + 1, bbox=rng.uniform(0, 90, (n, 1, 4)),
                           confidence=rng.random((n, 1)) < 0.5)[0]

    return build()


_leaf = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(allow_nan=True), st.text(max_size=8),
    st.binary(max_size=8),
    st.builds(lambda s, k: np.full(s, 1.5, dtype=k), st.lists(st.integers(0, 3), max_size=3),
              st.sampled_from(["f4", "f8", "i4", "u1", "bool", "c8", "U3", "O"])),
)
#: Arbitrary picklable structures of builtin containers, numbers, strings and numpy arrays.
structures = st.recursive(
    _leaf,
    lambda kids: st.one_of(st.lists(kids, max_size=4), st.tuples(kids, kids),
                           st.dictionaries(st.sampled_from(["W_GT", "W_Pred", "W_Predictions", "S_Pred",
                                                            "BBox", "confidence", "S_GT", "x"]), kids,
                                           max_size=4)),
    max_leaves=12,
)


class _Call:
    """Pickles as ``fn(*args)``: the shape of every pickle exploit."""

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self.fn, self.args = fn, args

    def __reduce__(self):
        return (self.fn, self.args)


def hostile(marker: Path) -> st.SearchStrategy[bytes]:
    """Pickles whose payload, if it ran, would create ``marker`` (any protocol, nested or not)."""
    m = str(marker)
    calls = [
        _Call(os.mkdir, m),
        _Call(builtins.exec, f"import os; os.mkdir({m!r})"),
        _Call(builtins.eval, f"__import__('os').mkdir({m!r})"),
        _Call(os.makedirs, m),
        _Call(pickle.loads, pickle.dumps(_Call(os.mkdir, m))),
    ]
    wraps = [lambda c: c, lambda c: [{"W_GT": c}], lambda c: [{"W_GT": np.zeros((2, 2)), "x": (c,)}]]
    return st.builds(lambda c, w, proto: pickle.dumps(w(c), protocol=proto),
                     st.sampled_from(calls), st.sampled_from(wraps), st.integers(0, 5))


def _write(work: Path, name: str, data: bytes) -> Path:
    path = work / name
    path.write_bytes(data)
    return path


# -- safe_load / read_view -----------------------------------------------------------------------------


def _pickles(work: Path) -> st.SearchStrategy[bytes]:
    valid = st.one_of(
        st.builds(lambda f, proto: pickle.dumps(f, protocol=proto), _frames_strategy(), st.integers(0, 5)),
        st.builds(lambda s, proto: pickle.dumps(s, protocol=proto), structures, st.integers(0, 5)),
    )
    evil = hostile(_marker(work))
    return st.one_of(st.binary(max_size=600), valid, valid.flatmap(mutated), evil, evil.flatmap(mutated))


@FUZZ
@given(data=st.data())
def test_safe_load_and_read_view(work: Path, data: st.DataObject) -> None:
    blob = data.draw(_pickles(work))
    path = _write(work, "CAM_1.pkl", blob)
    loads_or_mbw_error(safe_load, path)
    loads_or_mbw_error(read_view, path)
    assert not _marker(work).exists(), "a pickle payload ran"


@FUZZ
@given(data=st.data())
def test_load_zoo(work: Path, data: st.DataObject) -> None:
    """A folder of two views: one valid, one from the fuzzer (structure or bytes)."""
    folder = work / "annot"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    good = data.draw(_frames_strategy())
    (folder / "CAM_1.pkl").write_bytes(pickle.dumps(good, protocol=4))
    other = data.draw(st.one_of(
        st.builds(lambda f: pickle.dumps(f, protocol=4), _frames_strategy()),
        st.builds(lambda s: pickle.dumps([s, s], protocol=4), structures),
        st.builds(lambda s: pickle.dumps(s, protocol=4), st.lists(st.dictionaries(
            st.sampled_from(["W_GT", "W_Predictions", "BBox", "confidence", "S_Pred"]), _leaf), max_size=4)),
        _pickles(work),
    ))
    (folder / "CAM_2.pkl").write_bytes(other)
    if loads_or_mbw_error(load_zoo, folder):
        z = load_zoo(folder)
        assert z.W_gt.shape[:2] == (z.num_frames, 2) and z.W_gt.dtype == np.float32
    assert not _marker(work).exists(), "a pickle payload ran"


# -- DeepLabCut CSV ------------------------------------------------------------------------------------


@st.composite
def dlc_files(draw: st.DrawFn) -> bytes:
    n, p = draw(st.integers(1, 6)), draw(st.integers(1, 4))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    W = rng.uniform(0, 100, (n, p, 2))
    W[rng.random((n, p)) < 0.3] = np.nan
    buf = io.StringIO()
    path = Path(os.devnull)
    with pytest.MonkeyPatch.context() as mp:  # capture the text instead of writing a file
        mp.setattr("mbw.io.dlc.write_text_atomic", lambda _p, text: buf.write(text))
        write_dlc_csv(path, W, rng.random((n, p)), [f"b{k}" for k in range(p)])
    rows = list(csv.reader(io.StringIO(buf.getvalue())))
    for _ in range(draw(st.integers(0, 3))):  # cell- and line-level edits
        op = draw(st.sampled_from(["cell", "drop", "dup", "short"]))
        r = draw(st.integers(0, len(rows) - 1))
        if op == "cell" and rows[r]:
            rows[r][draw(st.integers(0, len(rows[r]) - 1))] = draw(
                st.one_of(st.text(max_size=6), st.sampled_from(["x", "y", "likelihood", "nan", "inf", "-1e999",
                                                                "scorer", "bodyparts", "coords", ""])))
        elif op == "drop" and len(rows) > 1:
            del rows[r]
        elif op == "dup":
            rows.insert(r, list(rows[r]))
        elif op == "short" and rows[r]:
            del rows[r][draw(st.integers(0, len(rows[r]) - 1)):]
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    text = out.getvalue().encode()
    return draw(st.one_of(st.just(text), mutated(text)))


@FUZZ
@given(blob=st.one_of(st.binary(max_size=600), dlc_files()))
def test_read_dlc_csv(work: Path, blob: bytes) -> None:
    path = _write(work, "view.csv", blob)
    if loads_or_mbw_error(read_dlc_csv, path):
        W, lik, names, index = read_dlc_csv(path)
        assert W.ndim == 3 and W.shape[1:] == (len(names), 2) and len(index) == len(W)
    loads_or_mbw_error(read_dlc_csv, path, Skeleton.generic(3), 0.5)


# -- COCO JSON -----------------------------------------------------------------------------------------

_json = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-(2**40), 2**40), st.floats(allow_nan=False,
              allow_infinity=False), st.text(max_size=6)),
    lambda kids: st.one_of(st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=4), kids, max_size=3)),
    max_leaves=8,
)


def _coco_doc(seed: int, n: int, v: int, p: int) -> dict:
    rng = np.random.default_rng(seed)
    W = rng.uniform(0, 90, (n, v, p, 2))
    W[rng.random((n, v, p)) < 0.3] = np.nan
    sk = Skeleton(names=tuple(f"j{k}" for k in range(p)), bones=tuple((k, k + 1) for k in range(p - 1)))
    names = [[f"CAM_{j + 1}/{i:04d}.jpg" for i in range(n)] for j in range(v)]
    buf = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("mbw.io.coco.write_text_atomic", lambda _p, text: buf.write(text))
        write_coco(Path(os.devnull), W, sk, names, [(96, 72)] * v)
    return json.loads(buf.getvalue())


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(node, dict):
        for k, val in node.items():
            out += _paths(val, (*prefix, k))
    elif isinstance(node, list):
        for i, val in enumerate(node):
            out += _paths(val, (*prefix, i))
    return out


@st.composite
def coco_files(draw: st.DrawFn) -> bytes:
    doc = _coco_doc(draw(st.integers(0, 2**16)), draw(st.integers(1, 3)), draw(st.integers(1, 2)),
                    draw(st.integers(1, 4)))
    if draw(st.booleans()):  # forget mbw's own layout keys: views from folder names
        for im in doc["images"]:
            im.pop("mbw_frame"), im.pop("mbw_view")
    for _ in range(draw(st.integers(1, 3))):  # replace or delete a random node
        where = draw(st.sampled_from(_paths(doc)[1:]))
        parent = doc
        for k in where[:-1]:
            parent = parent[k]
        if draw(st.booleans()) and isinstance(parent, dict):
            del parent[where[-1]]
        else:
            parent[where[-1]] = draw(_json)
        if not _paths(doc)[1:]:
            break
    text = json.dumps(doc).encode()
    return draw(st.one_of(st.just(text), mutated(text)))


@FUZZ
@given(blob=st.one_of(st.binary(max_size=400), coco_files()))
def test_read_coco(work: Path, blob: bytes) -> None:
    path = _write(work, "labels.json", blob)
    if loads_or_mbw_error(read_coco, path):
        k = read_coco(path)
        assert k.W.shape[:3] == k.visibility.shape and k.W.shape[2] == k.skeleton.num_joints

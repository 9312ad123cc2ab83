"""Optical-flow backends behind one interface: checked point tracking between two frames.

Every backend turns an RGB frame into its own prepared form (:meth:`FlowBackend.prepare`) and
tracks a batch of point sets between frame pairs with a forward-backward check
(:meth:`FlowBackend.track`): a point ``p`` is carried to ``p'`` on the second frame, ``p'`` is
carried back to ``p''``, and the error ``|p'' - p|`` (pixels) is returned with a per-point ok flag
(tracker status, points inside the image).

- ``lk``: OpenCV pyramidal Lucas-Kanade on grayscale (default; needs no weights);
- ``dis``: OpenCV DIS dense flow, sampled bilinearly at the points;
- ``raft_large`` / ``raft_small`` (``raft`` = large): torchvision RAFT, weights from a local file
  (never downloaded), on GPU when present; input padded to a multiple of 8 and unpadded.

Dense backends keep recent flow fields in a small in-memory store keyed by (view, frame, frame),
so the forward and the backward track of the same gap share the flow of each frame pair.
"""

from __future__ import annotations

import abc
import hashlib
import math
import os
from collections import OrderedDict
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np

from mbw.errors import ConfigError, InputError

#: one checked step: new points (A, 2) NaN where lost, forward-backward error (A,), ok (A,) bool
StepResult = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass
class TrackRequest:
    """Track ``points`` (A, 2) from prepared frame ``src`` to ``dst``.

    ``key`` (e.g. ``(view, i, j)``) identifies the pair for dense-flow reuse; ``(view, j, i)``
    is the same pair reversed.
    """

    src: Any
    dst: Any
    points: np.ndarray
    key: tuple[Hashable, int, int] | None = None


def in_image(points: np.ndarray, width: int, height: int) -> np.ndarray:
    """(A,) bool: ``points`` (A, 2) are finite and inside ``[0, W-1] x [0, H-1]``."""
    points = np.asarray(points, np.float64)
    with np.errstate(invalid="ignore"):
        return (
            np.isfinite(points).all(-1)
            & (points[:, 0] >= 0)
            & (points[:, 0] <= width - 1)
            & (points[:, 1] >= 0)
            & (points[:, 1] <= height - 1)
        )


def sample_bilinear(field: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear sample of ``field`` (H, W, C) at ``points`` (A, 2) (x, y pixels) -> (A, C).

    Pixel centres are at integer coordinates; points outside ``[0, W-1] x [0, H-1]`` give NaN.
    """
    h, w = field.shape[:2]
    points = np.asarray(points, np.float64).reshape(-1, 2)
    out = np.full((points.shape[0], field.shape[2]), np.nan, np.float32)
    ok = in_image(points, w, h)
    if not ok.any():
        return out
    x, y = points[ok, 0], points[ok, 1]
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    f = field.astype(np.float32, copy=False)
    top = f[y0, x0] * (1 - fx) + f[y0, x1] * fx
    bottom = f[y1, x0] * (1 - fx) + f[y1, x1] * fx
    out[ok] = top * (1 - fy) + bottom * fy
    return out


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB uint8 (or (H, W) gray) -> (H, W) uint8 gray, contiguous."""
    image = np.asarray(image)
    if image.ndim == 2:
        return np.ascontiguousarray(image, dtype=np.uint8)
    return cv2.cvtColor(np.ascontiguousarray(image, dtype=np.uint8), cv2.COLOR_RGB2GRAY)


def patch_ncc(a: np.ndarray, b: np.ndarray, pa: np.ndarray, pb: np.ndarray, radius: int = 10) -> np.ndarray:
    """(A,) normalised cross-correlation of gray patches of ``a`` at ``pa`` and ``b`` at ``pb``.

    ``a``, ``b`` (H, W) uint8; ``pa``, ``pb`` (A, 2) sub-pixel centres; patches are
    ``2 * radius + 1`` pixels square. Two flat patches score 1, one flat patch scores 0. An
    occluder sliding over a point makes consecutive patches disagree while the forward and
    backward flow can still agree (both follow the occluder), so this catches what the
    forward-backward check misses.
    """
    size = (2 * radius + 1, 2 * radius + 1)
    pa = np.asarray(pa, np.float32).reshape(-1, 2)
    pb = np.asarray(pb, np.float32).reshape(-1, 2)
    out = np.zeros(len(pa), np.float32)
    ok = np.isfinite(pa).all(-1) & np.isfinite(pb).all(-1)
    if not ok.any():
        return out
    idx = np.flatnonzero(ok)
    x = np.stack([cv2.getRectSubPix(a, size, (float(pa[k, 0]), float(pa[k, 1]))) for k in idx])
    y = np.stack([cv2.getRectSubPix(b, size, (float(pb[k, 0]), float(pb[k, 1]))) for k in idx])
    x = x.reshape(len(idx), -1).astype(np.float32)  # (A, S)
    y = y.reshape(len(idx), -1).astype(np.float32)
    x -= x.mean(1, keepdims=True)
    y -= y.mean(1, keepdims=True)
    vx, vy = (x * x).mean(1), (y * y).mean(1)
    flat_x, flat_y = vx < 1.0, vy < 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        score = (x * y).mean(1) / np.sqrt(vx * vy)
    score = np.where(flat_x & flat_y, 1.0, np.where(flat_x | flat_y, 0.0, score))
    out[idx] = score
    return out


class FlowBackend(abc.ABC):
    """Checked point tracking between frame pairs (see module docstring)."""

    name: ClassVar[str]

    @abc.abstractmethod
    def prepare(self, image: np.ndarray) -> Any:
        """(H, W, 3) uint8 RGB -> the backend's frame representation."""

    @abc.abstractmethod
    def track(self, requests: Sequence[TrackRequest]) -> list[StepResult]:
        """Forward-backward tracking for each request."""

    def cache_settings(self) -> dict[str, Any]:
        """The settings that change results (part of the on-disk cache key)."""
        return {"name": self.name}

    def gray(self, frame: Any) -> np.ndarray:
        """(H, W) uint8 grayscale of a prepared frame (for the appearance check)."""
        return to_gray(frame)

    def to(self, device: Any) -> FlowBackend:
        """Move any model to ``device`` (no-op for OpenCV backends)."""
        return self


# -- Lucas-Kanade ----------------------------------------------------------------------------
class LucasKanadeBackend(FlowBackend):
    """OpenCV pyramidal Lucas-Kanade (``cv2.calcOpticalFlowPyrLK``) on grayscale frames."""

    name = "lk"

    def __init__(
        self,
        win_size: int = 15,
        max_level: int = 3,
        iterations: int = 30,
        epsilon: float = 0.01,
        min_eig_threshold: float = 1e-4,
        crop: bool = True,
    ) -> None:
        if win_size < 3 or max_level < 0:
            raise ConfigError(f"lk: win_size must be >= 3 and max_level >= 0, got {win_size}, {max_level}")
        self.win_size = int(win_size)
        self.max_level = int(max_level)
        self.iterations = int(iterations)
        self.epsilon = float(epsilon)
        self.min_eig_threshold = float(min_eig_threshold)
        self.crop = bool(crop)
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, self.iterations, self.epsilon)

    def cache_settings(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "win_size": self.win_size,
            "max_level": self.max_level,
            "iterations": self.iterations,
            "epsilon": self.epsilon,
            "min_eig_threshold": self.min_eig_threshold,
            "crop": self.crop,
        }

    def prepare(self, image: np.ndarray) -> np.ndarray:
        return to_gray(image)  # (H, W) uint8

    def _lk(self, a: np.ndarray, b: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p1, status, _ = cv2.calcOpticalFlowPyrLK(
            a,
            b,
            pts.reshape(-1, 1, 2).astype(np.float32),
            None,
            winSize=(self.win_size, self.win_size),
            maxLevel=self.max_level,
            criteria=self._criteria,
            minEigThreshold=self.min_eig_threshold,
        )
        return p1.reshape(-1, 2), status.reshape(-1).astype(bool)

    def _crop(
        self, a: np.ndarray, b: np.ndarray, pts: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Both frames cut to the points' extent plus the pyramid's reach, and the offset (2,).

        LK builds an image pyramid of both frames on every call; for a few joints of one animal
        in a large frame most of it is never looked at. The margin covers the window at the
        coarsest level; the corner is aligned to the pyramid's scale so that levels line up.
        """
        h, w = a.shape[:2]
        if not self.crop:
            return a, b, np.zeros(2, np.float32)
        scale = 2**self.max_level
        margin = max(self.win_size * scale, 64)
        x0 = max(int(np.floor(pts[:, 0].min())) - margin, 0) // scale * scale
        y0 = max(int(np.floor(pts[:, 1].min())) - margin, 0) // scale * scale
        x1 = min(int(np.ceil(pts[:, 0].max())) + margin + 1, w)
        y1 = min(int(np.ceil(pts[:, 1].max())) + margin + 1, h)
        if (x1 - x0) * (y1 - y0) > 0.7 * w * h:
            return a, b, np.zeros(2, np.float32)
        return a[y0:y1, x0:x1], b[y0:y1, x0:x1], np.array([x0, y0], np.float32)

    def track(self, requests: Sequence[TrackRequest]) -> list[StepResult]:
        out: list[StepResult] = []
        for r in requests:
            pts = np.asarray(r.points, np.float32).reshape(-1, 2)
            a_count = pts.shape[0]
            new = np.full((a_count, 2), np.nan, np.float32)
            err = np.full(a_count, np.nan, np.float32)
            ok = np.zeros(a_count, bool)
            h, w = r.src.shape[:2]
            start_ok = in_image(pts, w, h)
            if start_ok.any():
                p = pts[start_ok]
                src, dst, off = self._crop(r.src, r.dst, p)
                p = p - off
                p1, st1 = self._lk(src, dst, p)
                # inside the image (and the crop, which reaches far beyond one step's motion)
                st1 &= in_image(p1 + off, w, h) & in_image(p1, src.shape[1], src.shape[0])
                p0, st0 = self._lk(dst, src, np.where(st1[:, None], p1, p))
                p, p1, p0 = p + off, p1 + off, p0 + off
                e = np.linalg.norm(p0 - p, axis=-1).astype(np.float32)
                good = st1 & st0
                idx = np.flatnonzero(start_ok)
                new[idx] = np.where(good[:, None], p1, np.nan)
                err[idx] = np.where(good, e, np.nan)
                ok[idx] = good
            out.append((new, err, ok))
        return out


# -- dense flow ------------------------------------------------------------------------------
class FlowStore:
    """A bounded in-memory store of flow-field pairs keyed by ``(view, i, j)``."""

    def __init__(self, max_bytes: int = 512 * 2**20) -> None:
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._bytes = 0
        self.hits = 0
        self.misses = 0

    @staticmethod
    def _norm(key: tuple) -> tuple[tuple, bool]:
        view, i, j = key
        return ((view, i, j), False) if i <= j else ((view, j, i), True)

    def get(self, key: tuple | None) -> tuple[np.ndarray, np.ndarray] | None:
        """(flow src->dst, flow dst->src) for ``key`` or None."""
        if key is None:
            return None
        k, swapped = self._norm(key)
        item = self._items.get(k)
        if item is None:
            self.misses += 1
            return None
        self.hits += 1
        self._items.move_to_end(k)
        return (item[1], item[0]) if swapped else item

    def put(self, key: tuple | None, fwd: np.ndarray, bwd: np.ndarray) -> None:
        if key is None or self.max_bytes <= 0:
            return
        k, swapped = self._norm(key)
        if k in self._items:
            return
        item = (bwd, fwd) if swapped else (fwd, bwd)
        self._items[k] = item
        self._bytes += fwd.nbytes + bwd.nbytes
        while self._bytes > self.max_bytes and len(self._items) > 1:
            _, (a, b) = self._items.popitem(last=False)
            self._bytes -= a.nbytes + b.nbytes


class DenseFlowBackend(FlowBackend):
    """Base for dense backends: flows both ways per pair, sampled at the points."""

    def __init__(self, max_store_bytes: int = 512 * 2**20) -> None:
        self.store = FlowStore(max_store_bytes)
        self.computed = 0  # flow pairs computed (each is two fields)

    @abc.abstractmethod
    def flows(self, pairs: Sequence[tuple[Any, Any]]) -> list[tuple[np.ndarray, np.ndarray]]:
        """For each (src, dst): (flow src->dst, flow dst->src), each (H, W, 2) float32."""

    def track(self, requests: Sequence[TrackRequest]) -> list[StepResult]:
        fields: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(requests)
        todo: dict[Hashable, int] = {}  # normalised key -> index into pairs
        pairs: list[tuple[Any, Any]] = []
        owner: list[int] = []  # the request each pair is computed for
        for i, r in enumerate(requests):
            fields[i] = self.store.get(r.key)
            if fields[i] is not None:
                continue
            norm = ("request", i) if r.key is None else FlowStore._norm(r.key)[0]
            if norm not in todo:  # the same pair twice in one call is computed once
                todo[norm] = len(pairs)
                pairs.append((r.src, r.dst))
                owner.append(i)
        computed = self.flows(pairs) if pairs else []
        self.computed += len(pairs)
        for j, i in enumerate(owner):
            fields[i] = computed[j]
            self.store.put(requests[i].key, *computed[j])
        for i, r in enumerate(requests):
            if fields[i] is None:
                assert r.key is not None  # a keyless request owns its pair, so its field is set above
                j = todo[FlowStore._norm(r.key)[0]]
                fwd, bwd = computed[j]
                fields[i] = (fwd, bwd) if requests[owner[j]].key == r.key else (bwd, fwd)
        out: list[StepResult] = []
        for r, f in zip(requests, fields, strict=True):
            assert f is not None
            out.append(fb_check_dense(r.points, f[0], f[1]))
        return out


def fb_check_dense(points: np.ndarray, fwd: np.ndarray, bwd: np.ndarray) -> StepResult:
    """Carry ``points`` (A, 2) with ``fwd`` (H, W, 2) and back with ``bwd``; see :class:`FlowBackend`."""
    pts = np.asarray(points, np.float32).reshape(-1, 2)
    h, w = fwd.shape[:2]
    p1 = pts + sample_bilinear(fwd, pts)
    inside = in_image(p1, w, h)
    p1 = np.where(inside[:, None], p1, np.nan)
    p0 = p1 + sample_bilinear(bwd, p1)
    err = np.linalg.norm(p0 - pts, axis=-1).astype(np.float32)
    ok = inside & np.isfinite(err)
    return np.where(ok[:, None], p1, np.nan).astype(np.float32), np.where(ok, err, np.nan), ok


class DISBackend(DenseFlowBackend):
    """OpenCV DIS dense optical flow on grayscale frames."""

    name = "dis"
    PRESETS: ClassVar[dict[str, int]] = {
        "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
        "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
        "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
    }

    def __init__(self, preset: str = "medium", max_store_bytes: int = 512 * 2**20) -> None:
        super().__init__(max_store_bytes)
        if preset not in self.PRESETS:
            raise ConfigError(f"dis: preset must be one of {sorted(self.PRESETS)}, got {preset!r}")
        self.preset = preset
        self._dis = cv2.DISOpticalFlow.create(self.PRESETS[preset])

    def cache_settings(self) -> dict[str, Any]:
        return {"name": self.name, "preset": self.preset}

    def prepare(self, image: np.ndarray) -> np.ndarray:
        return to_gray(image)  # (H, W) uint8

    def _flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Flow a -> b (H, W, 2) float32."""
        # OpenCV's stub wants an output array; the binding takes None and allocates it
        return self._dis.calc(a, b, None)  # type: ignore[call-overload]

    def flows(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(self._flow(a, b), self._flow(b, a)) for a, b in pairs]


# -- RAFT ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RaftWeightsInfo:
    """Metadata of the published torchvision RAFT weights (for messages only: never fetched)."""

    arch: str
    name: str
    file_name: str
    url: str
    num_params: int
    metrics: dict


def known_raft_weights() -> list[RaftWeightsInfo]:
    """The torchvision RAFT weight files a user can download themselves and pass as ``weights``."""
    from torchvision.models.optical_flow import Raft_Large_Weights, Raft_Small_Weights

    out = []
    for arch, enum_ in (("raft_large", Raft_Large_Weights), ("raft_small", Raft_Small_Weights)):
        for w in enum_:
            out.append(
                RaftWeightsInfo(
                    arch=arch,
                    name=w.name,
                    file_name=w.url.rsplit("/", 1)[-1],
                    url=w.url,
                    num_params=int(w.meta.get("num_params", 0)),
                    metrics=dict(w.meta.get("_metrics", {})),
                )
            )
    return out


def file_identity(path: str | os.PathLike) -> dict[str, Any]:
    """Path, size and mtime of a file (cache keys)."""
    p = Path(path)
    st = p.stat()
    return {"path": str(p.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def check_weights_file(weights: str | os.PathLike, arch: str = "raft_large") -> Path:
    """InputError unless ``weights`` is an existing file (cheap; call before heavy work)."""
    path = Path(weights)
    if not path.exists():
        hint = ", ".join(w.file_name for w in known_raft_weights() if w.arch == arch)
        raise InputError(path, f"RAFT weights file not found (expected a local {arch} .pth, e.g. {hint})")
    if not path.is_file():
        raise InputError(path, "RAFT weights must be a file, got a folder")
    return path


def load_raft(arch: str, weights: str | os.PathLike | None) -> Any:
    """Build torchvision ``raft_large`` / ``raft_small`` and load ``weights`` (a local file).

    ``weights=None`` leaves the random initialisation (for tests; cannot track). A missing,
    unreadable or mismatched file raises :class:`~mbw.errors.InputError` naming it.
    """
    import torch
    from torchvision.models.optical_flow import raft_large, raft_small

    builders = {"raft_large": raft_large, "raft_small": raft_small}
    if arch not in builders:
        raise ConfigError(f"unknown RAFT architecture {arch!r}; use raft_large or raft_small")
    if weights is not None:
        check_weights_file(weights, arch)
    model = builders[arch](weights=None, progress=False)
    if weights is None:
        return model.eval()
    path = Path(weights)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt file, not a torch file, unsafe pickle
        raise InputError(path, f"not a readable torch weights file ({type(exc).__name__})") from None
    if isinstance(state, dict):
        for k in ("state_dict", "model"):
            if k in state and isinstance(state[k], dict):
                state = state[k]
    if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
        raise InputError(path, "expected a state_dict (a mapping of parameter names to tensors)")
    state = {k.removeprefix("module."): v for k, v in state.items()}
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        own = model.state_dict()
        missing = [k for k in own if k not in state]
        extra = [k for k in state if k not in own]
        shape = [
            k for k in own if k in state and tuple(own[k].shape) != tuple(getattr(state[k], "shape", ()))
        ]
        detail = f"{len(missing)} missing, {len(extra)} unexpected, {len(shape)} wrong-shape tensors"
        if not (missing or extra or shape):
            detail = str(exc).splitlines()[0]
        raise InputError(path, f"weights do not match {arch} ({detail})") from None
    return model.eval()


class RaftBackend(DenseFlowBackend):
    """torchvision RAFT; frames are (H, W, 3) uint8 RGB arrays, batched by image size."""

    name = "raft"
    #: RAFT's correlation pyramid needs at least this many pixels per side
    MIN_SIDE = 128

    def __init__(
        self,
        arch: str = "raft_large",
        weights: str | os.PathLike | None = None,
        device: str | None = None,
        num_flow_updates: int = 12,
        max_batch: int = 4,
        max_store_bytes: int = 512 * 2**20,
    ) -> None:
        super().__init__(max_store_bytes)
        import torch

        self.arch = arch
        self.weights = None if weights is None else str(weights)
        self.model = load_raft(arch, weights)
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.model.to(self.device)
        self.num_flow_updates = int(num_flow_updates)
        self.max_batch = max(int(max_batch), 1)

    def to(self, device: Any) -> RaftBackend:
        import torch

        self.device = torch.device(device)
        self.model.to(self.device)
        return self

    def cache_settings(self) -> dict[str, Any]:
        w: Any = None
        if self.weights is not None:
            h = hashlib.sha256(Path(self.weights).read_bytes()).hexdigest()
            w = {**file_identity(self.weights), "sha256": h}
        return {"name": self.name, "arch": self.arch, "weights": w, "num_flow_updates": self.num_flow_updates}

    def prepare(self, image: np.ndarray) -> np.ndarray:
        image = np.asarray(image)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=-1)
        return np.ascontiguousarray(image, dtype=np.uint8)  # (H, W, 3)

    @classmethod
    def padded_size(cls, height: int, width: int) -> tuple[int, int]:
        """(H', W'): at least ``MIN_SIDE`` and a multiple of 8."""
        return (
            max(int(math.ceil(height / 8) * 8), cls.MIN_SIDE),
            max(int(math.ceil(width / 8) * 8), cls.MIN_SIDE),
        )

    def flow_batch(self, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """Flow from ``src`` to ``dst`` ((B, H, W, 3) uint8 RGB each) -> (B, H, W, 2) float32."""
        import torch
        import torch.nn.functional as F

        b, h, w, _ = src.shape
        hp, wp = self.padded_size(h, w)

        def to_tensor(x: np.ndarray) -> torch.Tensor:
            t = torch.from_numpy(x).to(self.device).permute(0, 3, 1, 2).float()  # (B, 3, H, W)
            t = t / 127.5 - 1.0  # RAFT expects [-1, 1]
            return F.pad(t, (0, wp - w, 0, hp - h), mode="replicate")  # (B, 3, H', W')

        with torch.inference_mode():
            flows = self.model(to_tensor(src), to_tensor(dst), num_flow_updates=self.num_flow_updates)
            flow = flows[-1][:, :, :h, :w]  # (B, 2, H, W): unpad
        return flow.permute(0, 2, 3, 1).float().cpu().numpy()

    def flows(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
        out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(pairs)
        by_shape: dict[tuple[int, ...], list[int]] = {}
        for i, (a, _) in enumerate(pairs):
            by_shape.setdefault(a.shape, []).append(i)
        for idx in by_shape.values():
            for s in range(0, len(idx), self.max_batch):
                chunk = idx[s : s + self.max_batch]
                a = np.stack([pairs[i][0] for i in chunk])
                bb = np.stack([pairs[i][1] for i in chunk])
                # both directions in one forward pass: (2B, H, W, 2)
                f = self.flow_batch(np.concatenate([a, bb]), np.concatenate([bb, a]))
                k = len(chunk)
                for j, i in enumerate(chunk):
                    out[i] = (f[j], f[k + j])
        return [o for o in out if o is not None]


BACKENDS: dict[str, str] = {
    "lk": "OpenCV pyramidal Lucas-Kanade (default, no weights)",
    "dis": "OpenCV DIS dense optical flow",
    "raft": "torchvision RAFT large (weights: a local .pth file)",
    "raft_large": "torchvision RAFT large (weights: a local .pth file)",
    "raft_small": "torchvision RAFT small (weights: a local .pth file)",
}


def build_backend(name: str, weights: str | os.PathLike | None = None, **options: Any) -> FlowBackend:
    """The backend called ``name`` (see :data:`BACKENDS`); ``weights`` only for RAFT."""
    if name == "lk":
        backend: FlowBackend = LucasKanadeBackend(**options)
    elif name == "dis":
        backend = DISBackend(**options)
    elif name in ("raft", "raft_large", "raft_small"):
        arch = "raft_large" if name == "raft" else name
        return RaftBackend(arch=arch, weights=weights, **options)
    else:
        raise ConfigError(f"unknown flow backend {name!r}; choose one of {', '.join(BACKENDS)}")
    if weights is not None:
        raise ConfigError(f"flow backend {name!r} takes no weights (got {weights})")
    return backend

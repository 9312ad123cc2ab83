"""Synthetic scenes: generate (deterministic by seed), write in the MBW-Zoo layout, cache on disk.

A scene is a category's subject (:mod:`mbw.synth.categories`: a walking quadruped, or a person
walking, turning, gesturing and crouching) filmed by V handheld or static cameras
(:mod:`mbw.synth.cameras`, with lens distortion where the category's rig has it), rendered
lazily frame by frame (:mod:`mbw.synth.render`). The ground truth (2D per view, 3D, per-frame
cameras, visibility) is computed up front and is cheap; images are rendered on demand by
:meth:`Scene.render`. The quadruped's 3D is in metres, the person's in millimetres.

Written layout (:func:`write_scene`)::

    DIR/images/CAM_<k>/0000.jpg ...   k = 1..V
    DIR/annot/CAM_<k>.pkl             one dict per frame: W_GT (P, 2) manual labels, NaN rows
                                      on unlabeled frames; BBox (4,) on manual frames, NaN else
    DIR/ground_truth.npz              W, S, K, R, t, visible, manual_frames, box, W_manual, size,
                                      dist (V, 5) lens distortion (OpenCV order), metres_per_unit
    DIR/skeleton.json                 names, bones, left/right pairs
    DIR/scene.json                    generator version and parameters (written last)
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mbw.errors import ConfigError, InputError
from mbw.io.atomic import default_mode
from mbw.io.zoo import KEY_BBOX, KEY_W_GT, write_view
from mbw.skeleton import Skeleton
from mbw.synth.cameras import distort, handheld_cameras, lens_distortion, static_cameras
from mbw.synth.categories import CAMERA_KINDS, get_category
from mbw.synth.render import (
    BackgroundCaster,
    Body,
    LensWarp,
    Textures,
    joint_tolerance,
    joint_visibility,
    make_textures,
    project,
    render_capsules,
)

#: bump when the generator's output changes, so cached scenes are regenerated.
GENERATOR_VERSION = "synth-3"
FPS = 30.0
_MARKER = "scene.json"


@dataclass(eq=False)
class Scene:
    """A synthetic multi-view scene: ground truth arrays plus what is needed to render frames.

    Shapes: N frames, V views, P joints. Cameras: ``x_cam = R X + t``, undistorted pixel
    ``K x_cam / z``, then the lens distortion ``dist`` (zeros: a pinhole camera). ``S`` and ``t``
    are in the category's unit (``metres_per_unit``).
    """

    skeleton: Skeleton
    W: np.ndarray  # (N, V, P, 2) float32 ground-truth pixels (may lie outside the image)
    S: np.ndarray  # (N, P, 3) float32 world metres
    K: np.ndarray  # (V, 3, 3) float64
    R: np.ndarray  # (N, V, 3, 3) float64
    t: np.ndarray  # (N, V, 3) float64
    visible: np.ndarray  # (N, V, P) bool: inside the image and not covered by a nearer capsule
    manual_frames: np.ndarray  # (M,) int64 sorted frame indices with manual labels
    W_manual: np.ndarray  # (N, V, P, 2) float32 noisy clicks on manual frames, NaN elsewhere
    box: np.ndarray  # (N, V, 4) float32 ground-truth box x0, y0, x1, y1 (NaN if off-image)
    size: tuple[int, int]  # (width, height)
    seed: int
    params: dict[str, Any]
    textures: Textures = field(repr=False)
    body: Body = field(repr=False)
    #: (V, 5) OpenCV k1, k2, p1, p2, k3; zeros (or left empty: filled with zeros) for pinholes
    dist: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    category: str = "quadruped"
    metres_per_unit: float = 1.0
    _casters: dict[int, BackgroundCaster] = field(default_factory=dict, repr=False)
    _lenses: dict[int, LensWarp | None] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.dist.size == 0:
            self.dist = np.zeros((self.W.shape[1], 5))

    @property
    def num_frames(self) -> int:
        return self.W.shape[0]

    @property
    def num_views(self) -> int:
        return self.W.shape[1]

    @property
    def num_joints(self) -> int:
        return self.W.shape[2]

    @property
    def view_names(self) -> list[str]:
        return [f"CAM_{k + 1}" for k in range(self.num_views)]

    @property
    def manual(self) -> np.ndarray:
        """(N, V) bool: the sample is a manual label."""
        m = np.zeros((self.num_frames, self.num_views), bool)
        m[self.manual_frames] = True
        return m

    def render_buffers(self, frame: int, view: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frame ``frame`` of view ``view``: (image (H, W, 3) uint8 RGB, zbuf (H, W) metres with
        inf on the background, ids (H, W) int16 bone index or -1)."""
        if not (0 <= frame < self.num_frames and 0 <= view < self.num_views):
            raise IndexError(f"frame {frame} / view {view} out of range "
                             f"({self.num_frames} frames, {self.num_views} views)")
        if view not in self._lenses:
            d = self.dist[view]
            self._lenses[view] = LensWarp(self.K[view], d, self.size) if np.any(d != 0) else None
        lens = self._lenses[view]
        K, size = (self.K[view], self.size) if lens is None else (lens.K, lens.size)
        caster = self._casters.get(view)
        if caster is None:
            caster = self._casters[view] = BackgroundCaster(K, size)
        m = self.metres_per_unit
        X = self.S[frame].astype(np.float64) * m
        R, t = self.R[frame, view], self.t[frame, view] * m
        back, front = self.body.forward_joints
        mid = 0.5 * (X[back, :2] + X[front, :2])
        heading = math.atan2(X[front, 1] - X[back, 1], X[front, 0] - X[back, 0])
        image = caster.render(self.textures, R, t, shadow=(mid, heading))
        image, zbuf, ids = render_capsules(image, X, K, R, t, self.body, self.textures.coat)
        if lens is not None:
            image, zbuf = lens.warp(image), lens.warp(zbuf.astype(np.float32), nearest=True)
            ids = lens.warp(ids.astype(np.float32), nearest=True).astype(np.int16)
        image = cv2.GaussianBlur(image, (3, 3), 0.6)
        return np.clip(image + 0.5, 0, 255).astype(np.uint8), zbuf, ids

    def render(self, frame: int, view: int) -> np.ndarray:
        """Frame ``frame`` of view ``view`` as (H, W, 3) uint8 RGB."""
        return self.render_buffers(frame, view)[0]


def _check_params(views: int, frames: int, size: tuple[int, int], seed: int,
                  label_fraction: float, click_noise_px: float) -> tuple[int, int]:
    if not isinstance(views, int | np.integer) or not 1 <= views <= 8:
        raise ConfigError(f"synthetic scene: views must be an integer in 1..8, got {views!r}")
    if not isinstance(frames, int | np.integer) or frames < 2:
        raise ConfigError(f"synthetic scene: frames must be an integer >= 2, got {frames!r}")
    try:
        width, height = (int(x) for x in size)
    except (TypeError, ValueError):
        raise ConfigError(f"synthetic scene: size must be (width, height), got {size!r}") from None
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise ConfigError(f"synthetic scene: width and height must be in 16..4096, got {size!r}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"synthetic scene: seed must be an integer >= 0, got {seed!r}")
    if not 0.0 < float(label_fraction) <= 1.0:
        raise ConfigError(f"synthetic scene: label_fraction must be in (0, 1], got {label_fraction!r}")
    if not float(click_noise_px) >= 0.0:
        raise ConfigError(f"synthetic scene: click_noise_px must be >= 0, got {click_noise_px!r}")
    return width, height


def manual_frame_sample(frames: int, label_fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Sorted frame indices: ``max(2, round(fraction * N))`` frames, one drawn uniformly from
    each of that many equal consecutive strata (a uniform sample spread over the sequence)."""
    m = min(frames, max(2, int(round(label_fraction * frames))))
    bounds = np.floor(np.linspace(0, frames, m + 1)).astype(np.int64)
    return np.array([rng.integers(bounds[i], bounds[i + 1]) for i in range(m)], np.int64)


def _check_kind(category: str, cameras: str | None) -> tuple[str, str]:
    cat = get_category(category)
    kind = cat.cameras if cameras is None else cameras
    if kind not in CAMERA_KINDS:
        raise ConfigError(f"synthetic scene: cameras must be one of {', '.join(CAMERA_KINDS)}, got {cameras!r}")
    return cat.name, kind


def generate_scene(views: int = 2, frames: int = 300, size: tuple[int, int] = (320, 240),
                   seed: int = 0, label_fraction: float = 0.015,
                   click_noise_px: float = 1.0, category: str = "quadruped",
                   cameras: str | None = None) -> Scene:
    """Generate a synthetic scene (ground truth now, images lazily via :meth:`Scene.render`).

    ``category`` is ``"quadruped"`` (metres, handheld pinhole cameras by default) or
    ``"human"`` (17 Human3.6M joints, millimetres, static cameras with lens distortion by
    default); ``cameras`` (``"handheld"`` or ``"static"``) overrides the category's default.
    Deterministic by ``seed``; the animation does not depend on ``views``, ``size`` or the
    cameras. Raises :class:`~mbw.errors.ConfigError` for parameters out of range.
    """
    width, height = _check_params(views, frames, size, seed, label_fraction, click_noise_px)
    name, kind = _check_kind(category, cameras)
    cat = get_category(name)
    rig = cat.rig(kind)
    r_anim, r_cam, r_tex, r_lab, r_body = (np.random.default_rng(s)
                                           for s in np.random.SeedSequence(int(seed)).spawn(5))
    per_unit = 1.0 / cat.metres_per_unit
    X_anim = cat.animate(int(frames), r_anim, FPS)  # (N, P, 3) metres
    S = (X_anim * per_unit).astype(np.float32)  # (N, P, 3) in the category's unit
    X = S.astype(np.float64) * cat.metres_per_unit  # (N, P, 3) metres, as written
    centroid = X_anim.mean(1)
    centroid[:, 2] = rig.aim_height
    if kind == "handheld":
        K, R, t, _ = handheld_cameras(centroid, int(views), (width, height), r_cam, fps=FPS, rig=rig)
    else:
        K, R, t, _ = static_cameras(centroid, int(views), (width, height), r_cam, rig)
    dist = lens_distortion(int(views), rig, r_cam)
    Xv = X[:, None]  # (N, 1, P, 3)
    uv, xc = project(Xv, K[None], R, t)  # (N, V, P, 2) undistorted, (N, V, P, 3)
    body = cat.body(r_body)
    visible = np.zeros(uv.shape[:3], bool)
    for v in range(int(views)):
        if np.any(dist[v] != 0):
            # occlusion on the undistorted canvas the renderer draws on; inside the distorted image
            lens = LensWarp(K[v], dist[v], (width, height))
            uv[:, v] = distort(uv[:, v], K[v], dist[v])
            q = np.round(uv[:, v])
            inside = (q[..., 0] >= 0) & (q[..., 0] <= width - 1) & (q[..., 1] >= 0) & (q[..., 1] <= height - 1)
            visible[:, v] = inside & joint_visibility(X, lens.K, R[:, v], t[:, v], lens.size,
                                                      body.bones, body.radii)
        else:
            visible[:, v] = joint_visibility(X, K[v], R[:, v], t[:, v], (width, height), body.bones,
                                             body.radii)
    # Ground-truth box: joints padded by their projected capsule radius, clipped to the image.
    f = 0.5 * (K[:, 0, 0] + K[:, 1, 1])[None, :, None]
    pad = f * (joint_tolerance(X.shape[1], body.bones, body.radii) - 0.01) / xc[..., 2]
    box = np.stack([(uv[..., 0] - pad).min(-1), (uv[..., 1] - pad).min(-1),
                    (uv[..., 0] + pad).max(-1), (uv[..., 1] + pad).max(-1)], -1)
    box[..., 0::2] = box[..., 0::2].clip(0, width - 1)
    box[..., 1::2] = box[..., 1::2].clip(0, height - 1)
    empty = (box[..., 2] <= box[..., 0]) | (box[..., 3] <= box[..., 1])
    box[empty] = np.nan
    # Manual labels: clicks with Gaussian noise on the sampled frames (all views), kept where
    # the joint is inside the image even when occluded, NaN outside.
    manual_frames = manual_frame_sample(int(frames), float(label_fraction), r_lab)
    W_manual = np.full(uv.shape, np.nan, np.float32)
    lim = np.array([width - 1, height - 1], np.float64)
    clicks = uv[manual_frames] + r_lab.normal(0.0, float(click_noise_px), uv[manual_frames].shape)
    inside = ((uv[manual_frames] >= 0) & (uv[manual_frames] <= lim)).all(-1)
    W_manual[manual_frames] = np.where(inside[..., None], np.clip(clicks, 0, lim), np.nan)
    params = dict(views=int(views), frames=int(frames), size=[width, height], seed=int(seed),
                  label_fraction=float(label_fraction), click_noise_px=float(click_noise_px))
    if name != "quadruped" or kind != "handheld":
        params.update(category=name, cameras=kind)
    return Scene(skeleton=cat.skeleton(), W=uv.astype(np.float32), S=S,
                 K=K, R=R, t=t * per_unit, visible=visible, manual_frames=manual_frames,
                 W_manual=W_manual, box=box.astype(np.float32), size=(width, height), seed=int(seed),
                 params=params, textures=make_textures(r_tex), body=body, dist=dist, category=name,
                 metres_per_unit=cat.metres_per_unit)


def is_scene_dir(path: str | os.PathLike) -> bool:
    """True when ``path`` holds a complete scene written by :func:`write_scene`."""
    try:
        meta = json.loads((Path(path) / _MARKER).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("generator") == "mbw.synth"


def scene_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The ``scene.json`` of a written scene (generator version, parameters, manual frames)."""
    path = Path(path) / _MARKER
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(path, "not a synthetic scene (file not found)") from None
    except (OSError, ValueError) as exc:
        raise InputError(path, f"not a readable scene description ({exc})") from None
    return meta


def check_out_dir(out_dir: str | os.PathLike) -> Path:
    """``out_dir`` as a Path if a scene may be written there: missing, empty, or a previous
    scene (which is replaced). Otherwise :class:`~mbw.errors.InputError`."""
    out = Path(out_dir)
    if out.exists():
        if not out.is_dir():
            raise InputError(out, "exists and is not a folder; refusing to overwrite it")
        if any(out.iterdir()) and not is_scene_dir(out):
            raise InputError(out, "folder is not empty and is not a synthetic scene; refusing "
                             "to overwrite it (choose a new or empty folder)")
    return out


def _view_frames(scene: Scene, view: int) -> list[dict]:
    manual = set(scene.manual_frames.tolist())
    out = []
    nan_box = np.full(4, np.nan)
    for i in range(scene.num_frames):
        if i in manual:
            w = scene.W_manual[i, view].astype(np.float64)
            out.append({KEY_W_GT: w, KEY_BBOX: scene.box[i, view].astype(np.float64)})
        else:
            out.append({KEY_W_GT: np.full((scene.num_joints, 2), np.nan), KEY_BBOX: nan_box.copy()})
    return out


def _write_view_pickle(path: Path, frames: list[dict]) -> None:
    write_view(path, frames)


def _write_contents(scene: Scene, root: Path, progress: bool) -> None:
    from tqdm import tqdm

    digits = max(4, len(str(scene.num_frames - 1)))
    total = scene.num_frames * scene.num_views
    with tqdm(total=total, desc="rendering", unit="frame", disable=not progress) as bar:
        for v, name in enumerate(scene.view_names):
            folder = root / "images" / name
            folder.mkdir(parents=True)
            for i in range(scene.num_frames):
                bgr = cv2.cvtColor(scene.render(i, v), cv2.COLOR_RGB2BGR)
                ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
                if not ok:
                    raise OSError(f"JPEG encoding failed for {name} frame {i}")
                (folder / f"{i:0{digits}d}.jpg").write_bytes(buf.tobytes())
                bar.update(1)
    for v, name in enumerate(scene.view_names):
        _write_view_pickle(root / "annot" / f"{name}.pkl", _view_frames(scene, v))
    with open(root / "ground_truth.npz", "wb") as fh:
        np.savez_compressed(fh, W=scene.W, S=scene.S, K=scene.K, R=scene.R, t=scene.t,
                            visible=scene.visible, manual_frames=scene.manual_frames,
                            box=scene.box, W_manual=scene.W_manual,
                            size=np.array(scene.size, np.int64), dist=scene.dist,
                            metres_per_unit=np.float64(scene.metres_per_unit))
    scene.skeleton.save(root / "skeleton.json")
    meta = {"generator": "mbw.synth", "version": GENERATOR_VERSION, **scene.params,
            "view_names": scene.view_names, "manual_frames": scene.manual_frames.tolist(),
            "fps": FPS}
    (root / _MARKER).write_text(json.dumps(meta, indent=1) + "\n")


def write_scene(scene: Scene, out_dir: str | os.PathLike, progress: bool = False,
                replace: bool = True) -> Path:
    """Render and write ``scene`` to ``out_dir`` in the MBW-Zoo layout (see module docstring).

    Everything is written into a temporary folder beside ``out_dir`` and renamed into place at
    the end, so an interrupted write never leaves a half scene. A previous scene at ``out_dir``
    is replaced (``replace=True``) or kept (``replace=False``: the new one is discarded); any
    other non-empty folder is refused with :class:`~mbw.errors.InputError`. Returns ``out_dir``.
    """
    out = check_out_dir(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    tmp.chmod(default_mode(directory=True))  # the scene folder itself, once renamed into place
    try:
        _write_contents(scene, tmp, progress)
        if out.exists() and is_scene_dir(out) and not replace:
            shutil.rmtree(tmp)
            return out
        check_out_dir(out)
        trash = None
        if out.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, trash / "scene")
        try:
            os.replace(tmp, out)
        except OSError:
            if not is_scene_dir(out):  # somebody else's complete scene is fine; else re-raise
                raise
            shutil.rmtree(tmp)
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(tmp)
        raise
    return out


def default_cache_dir() -> Path:
    """``$MBW_CACHE`` if set, else ``~/.cache/mbw/scenes``."""
    env = os.environ.get("MBW_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "mbw" / "scenes"


def scene_key(views: int, frames: int, size: tuple[int, int], seed: int, label_fraction: float,
              click_noise_px: float = 1.0, category: str = "quadruped", cameras: str | None = None) -> str:
    """The cache folder name of a scene: generator version plus all parameters (the category
    and camera kind only where they differ from the quadruped with handheld cameras)."""
    w, h = (int(x) for x in size)
    name, kind = _check_kind(category, cameras)
    tag = "" if (name, kind) == ("quadruped", "handheld") else f"_{name}_{kind}"
    return (f"{GENERATOR_VERSION}{tag}_v{int(views)}_n{int(frames)}_{w}x{h}_s{int(seed)}"
            f"_lf{float(label_fraction):g}_cn{float(click_noise_px):g}")


def ensure_scene(cache_dir: str | os.PathLike | None = None, views: int = 2, frames: int = 300,
                 size: tuple[int, int] = (320, 240), seed: int = 0,
                 label_fraction: float = 0.015, click_noise_px: float = 1.0,
                 progress: bool = True, category: str = "quadruped", cameras: str | None = None) -> Path:
    """The folder of the scene with these parameters, generated and written on first use.

    Scenes are cached under ``cache_dir`` (default :func:`default_cache_dir`) in a folder named
    by :func:`scene_key`; a complete cached scene is reused without regenerating anything.
    """
    _check_params(views, frames, size, seed, label_fraction, click_noise_px)
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = root / scene_key(views, frames, size, seed, label_fraction, click_noise_px, category, cameras)
    if is_scene_dir(target) and scene_metadata(target).get("version") == GENERATOR_VERSION:
        return target
    if target.exists():  # a stale or foreign folder under our own cache key
        shutil.rmtree(target)
    scene = generate_scene(views=views, frames=frames, size=size, seed=seed,
                           label_fraction=label_fraction, click_noise_px=click_noise_px,
                           category=category, cameras=cameras)
    return write_scene(scene, target, progress=progress, replace=False)

"""COCO keypoints JSON: read and write multi-view keypoints in the COCO person-keypoints layout.

One ``images`` entry per (frame, view) and one ``annotations`` entry per labeled sample, with
``keypoints`` flattened as ``x, y, v`` (v = 0 not labeled, 1 labeled but occluded, 2 visible),
``bbox`` as ``x, y, w, h`` and the category's ``skeleton`` as 1-based joint pairs. mbw adds
``mbw_frame``/``mbw_view`` to each image (and ``mbw_pairs`` to the category) so that a file it
wrote reads back exactly, and ``info.mbw_images``: where each view's images are (its frame folder
or video, absolute). Other COCO files are arranged into views by the folder of each
``file_name`` (natural sort) and into frames by the frame number in the file names
(``cam1/img0005.png`` and ``cam2/img0005.png`` are one frame), so views may list different
images; without numbers, by file name order, which needs the same count in every view. Left/right
pairs come from the joint names (``left_eye``/``right_eye``) where the file has no ``mbw_pairs``.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mbw.boxes import tight_boxes
from mbw.errors import InputError
from mbw.io.atomic import write_text_atomic
from mbw.io.dlc import frame_number
from mbw.io.jsonfile import read_json
from mbw.io.zoo import natural_key
from mbw.skeleton import Skeleton, pairs_from_names


@dataclass
class CocoKeypoints:
    """Keypoints read from a COCO file, arranged as N frames x V views x P joints."""

    W: np.ndarray  # (N, V, P, 2) float32, NaN where v == 0 or no annotation
    visibility: np.ndarray  # (N, V, P) int8 COCO flags 0/1/2
    skeleton: Skeleton
    file_names: list[list[str]]  # V lists of N image file names
    image_sizes: np.ndarray  # (N, V, 2) int width, height
    boxes: np.ndarray  # (N, V, 4) float32 x0, y0, x1, y1, NaN where no annotation
    view_names: list[str]
    likelihood: np.ndarray | None = None  # (N, V, P) float32 from ``mbw_likelihood``, when written
    manual: np.ndarray | None = None  # (N, V) bool from ``mbw_manual``, when written
    paired: bool = True  # frames are the same instant across views (False: each view's images in order)
    images: list[dict | None] | None = None  # ``info.mbw_images``: per view {"path", "kind": "folder"|"video"} or None


def write_coco(
    path: str | os.PathLike,
    W: np.ndarray,
    skeleton: Skeleton,
    image_names: Sequence[Sequence[str]],
    image_sizes: np.ndarray | Sequence[Sequence[int]],
    boxes: np.ndarray | None = None,
    visible: np.ndarray | None = None,
    category: str = "animal",
    view_names: Sequence[str] | None = None,
    likelihood: np.ndarray | None = None,
    manual: np.ndarray | None = None,
    info: dict[str, Any] | None = None,
) -> None:
    """Write ``W`` (N, V, P, 2) as a COCO keypoints JSON, atomically.

    ``image_names``: V lists of N file names. ``image_sizes``: (V, 2) or (N, V, 2) width, height.
    ``boxes`` (N, V, 4) x0, y0, x1, y1 (default: the keypoints' extent). ``visible`` (N, V, P)
    bool marks present joints as visible (2) or occluded (1); default all present are 2.
    Samples without any present joint get an image entry but no annotation. ``likelihood``
    (N, V, P) and ``manual`` (N, V) bool go into each annotation as ``mbw_likelihood`` (a
    number or null per joint) and ``mbw_manual`` (COCO itself has no such fields). ``info``
    entries are added to the file's ``info``.
    """
    W = np.asarray(W, np.float64)
    if W.ndim != 4 or W.shape[-1] != 2:
        raise ValueError(f"W must be (N, V, P, 2), got {W.shape}")
    n, v, p, _ = W.shape
    if p != skeleton.num_joints:
        raise ValueError(f"W has {p} joints but the skeleton has {skeleton.num_joints}")
    if len(image_names) != v or any(len(names) != n for names in image_names):
        raise ValueError(f"image_names must be {v} lists of {n} names")
    sizes = np.asarray(image_sizes, np.int64)
    sizes = np.broadcast_to(sizes if sizes.ndim == 3 else sizes[None], (n, v, 2))
    present = np.isfinite(W).all(-1)  # (N, V, P)
    vis = np.ones((n, v, p), bool) if visible is None else np.asarray(visible, bool).reshape(n, v, p)
    names = [f"CAM_{k + 1}" for k in range(v)] if view_names is None else list(view_names)
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    for j in range(v):
        for i in range(n):
            image_id = len(images) + 1
            images.append(
                {
                    "id": image_id,
                    "file_name": str(image_names[j][i]),
                    "width": int(sizes[i, j, 0]),
                    "height": int(sizes[i, j, 1]),
                    "mbw_frame": i,
                    "mbw_view": j,
                }
            )
            m = present[i, j]
            if not m.any():
                continue
            flags = np.where(m, np.where(vis[i, j], 2, 1), 0)
            kp = np.zeros((p, 3))
            kp[m, :2] = W[i, j, m]
            kp[:, 2] = flags
            box = None if boxes is None else np.asarray(boxes[i, j], np.float64)
            if box is None or not np.isfinite(box).all():
                box = tight_boxes(W[i, j], m)
            bw, bh = float(box[2] - box[0]), float(box[3] - box[1])
            extra: dict[str, Any] = {}
            if likelihood is not None:
                extra["mbw_likelihood"] = [float(x) if np.isfinite(x) else None for x in likelihood[i, j]]
            if manual is not None:
                extra["mbw_manual"] = bool(manual[i, j])
            annotations.append(
                {
                    **extra,
                    "id": len(annotations) + 1,
                    "image_id": image_id,
                    "category_id": 1,
                    "iscrowd": 0,
                    "keypoints": [float(x) if k % 3 != 2 else int(x) for k, x in enumerate(kp.ravel())],
                    "num_keypoints": int(m.sum()),
                    "bbox": [float(box[0]), float(box[1]), bw, bh],
                    "area": bw * bh,
                }
            )
    doc = {
        "info": {"description": "written by mbw", "mbw_views": names, **(info or {})},
        "images": images,
        "annotations": annotations,
        "categories": [
            {
                "id": 1,
                "name": category,
                "supercategory": category,
                "keypoints": list(skeleton.names),
                "skeleton": [[a + 1, b + 1] for a, b in skeleton.bones],
                "mbw_pairs": [list(pair) for pair in skeleton.pairs],
            }
        ],
    }
    write_text_atomic(path, json.dumps(doc) + "\n")


def _layout(path: Path, images: list[dict], strict: bool) -> tuple[list[str], dict[int, tuple[int, int]], int, bool]:
    """View names, image id -> (frame, view), the frame count and whether frames are paired
    across views (see module docstring). Views of different image counts whose file names
    carry no frame numbers are an InputError when ``strict``, else each view's images in order."""
    if images and all("mbw_frame" in im and "mbw_view" in im for im in images):
        pos = {int(im["id"]): (int(im["mbw_frame"]), int(im["mbw_view"])) for im in images}
        v = 1 + max(j for _, j in pos.values())
        n = 1 + max(i for i, _ in pos.values())
        if len(set(pos.values())) != len(pos) or len(pos) != n * v:
            raise InputError(path, "mbw_frame/mbw_view do not form a complete frames x views grid")
        return [f"CAM_{k + 1}" for k in range(v)], pos, n, True
    groups: dict[str, list[dict]] = {}
    for im in images:
        groups.setdefault(str(Path(str(im["file_name"])).parent), []).append(im)
    names = sorted(groups, key=natural_key)
    view_names = [Path(nm).name or "CAM_1" for nm in names]
    found = {k: _numbers(g) for k, g in groups.items()}
    numbers = {k: nums for k, nums in found.items() if nums is not None}
    if len(numbers) == len(groups):  # every view's images have frame numbers: pair them by those
        rank = {f: i for i, f in enumerate(sorted(set().union(*(nums.values() for nums in numbers.values()))))}
        pos = {i: (rank[f], j) for j, name in enumerate(names) for i, f in numbers[name].items()}
        return view_names, pos, len(rank), True
    counts = {k: len(g) for k, g in groups.items()}
    paired = len(set(counts.values())) == 1
    if not paired and strict:
        detail = ", ".join(f"{k or '.'}: {c}" for k, c in counts.items())
        raise InputError(path, f"the views (image folders) list different numbers of images ({detail}) and the "
                         "file names carry no frame numbers, so their frames cannot be paired")
    pos = {}
    for j, name in enumerate(names):
        ordered = sorted(groups[name], key=lambda im: natural_key(str(im["file_name"])))
        for i, im in enumerate(ordered):
            pos[int(im["id"])] = (i, j)
    return view_names, pos, max(counts.values()), paired


def _numbers(group: list[dict]) -> dict[int, int] | None:
    """Image id -> the frame number in its file name, when every name has a distinct one."""
    out: dict[int, int] = {}
    for im in group:
        found = re.findall(r"\d+", Path(str(im["file_name"])).name)
        if not found:
            return None
        out[int(im["id"])] = int(found[-1])
    return out if len(set(out.values())) == len(out) else None


def read_coco(path: str | os.PathLike, category: str | int | None = None, strict: bool = True) -> CocoKeypoints:
    """Read a COCO keypoints JSON (see module docstring for how views are found).

    ``category`` picks a category by name or id when the file has several. When an image has
    several annotations, the one with the most labeled keypoints is used. ``strict=False``
    accepts views whose frames cannot be paired (``paired`` False: the caller places them).
    """
    path = Path(path)
    doc = read_json(path)
    try:
        return _read_doc(path, doc, category, strict)
    except (TypeError, ValueError, KeyError, AttributeError, IndexError, OverflowError) as exc:
        # a field of the wrong JSON type (null, a list where a number belongs, ...)
        raise InputError(path, f"malformed COCO file ({type(exc).__name__}: {exc})") from None


def _read_doc(path: Path, doc: Any, category: str | int | None, strict: bool) -> CocoKeypoints:
    if not isinstance(doc, dict) or not all(isinstance(doc.get(k), list) for k in ("images", "categories")):
        raise InputError(path, "not a COCO file: needs 'images' and 'categories' lists")
    cats = [c for c in doc["categories"] if isinstance(c, dict) and "keypoints" in c]
    if category is not None:
        cats = [c for c in cats if category in (c.get("name"), c.get("id"))]
    if len(cats) != 1:
        raise InputError(
            path, f"expected one keypoint category{'' if category is None else f' {category!r}'}, "
            f"found {len(cats)}"
        )
    cat = cats[0]
    try:
        bones = [(int(a) - 1, int(b) - 1) for a, b in cat.get("skeleton", [])]
        skeleton = Skeleton(
            names=tuple(cat["keypoints"]), bones=tuple(bones),
            pairs=tuple(tuple(pair) for pair in cat["mbw_pairs"]) if "mbw_pairs" in cat else
            tuple(pairs_from_names(list(cat["keypoints"]))),
        )
    except (TypeError, ValueError) as exc:
        raise InputError(path, f"invalid category keypoints/skeleton ({exc})") from None
    p = skeleton.num_joints
    images = doc["images"]
    if not images:
        raise InputError(path, "the file has no images")
    try:
        view_names, pos, n, paired = _layout(path, images, strict)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"malformed 'images' entries ({exc})") from None
    raw_info = doc.get("info")
    info: dict = raw_info if isinstance(raw_info, dict) else {}
    if len(info.get("mbw_views", [])) == len(view_names):
        view_names = [str(x) for x in info["mbw_views"]]
    where = info.get("mbw_images")
    where = where if isinstance(where, list) and len(where) == len(view_names) and all(
        isinstance(w, dict) or w is None for w in where) else None
    v = len(view_names)
    W = np.full((n, v, p, 2), np.nan, np.float32)
    visibility = np.zeros((n, v, p), np.int8)
    boxes = np.full((n, v, 4), np.nan, np.float32)
    sizes = np.zeros((n, v, 2), np.int64)
    file_names = [[""] * n for _ in range(v)]
    anns = [a for a in doc.get("annotations", []) if isinstance(a, dict)]
    likelihood = np.full((n, v, p), np.nan, np.float32) if any("mbw_likelihood" in a for a in anns) else None
    manual = np.zeros((n, v), bool) if any("mbw_manual" in a for a in anns) else None
    for im in images:
        i, j = pos[int(im["id"])]
        file_names[j][i] = str(im["file_name"])
        try:
            sizes[i, j] = (int(im.get("width", 0)), int(im.get("height", 0)))
        except (TypeError, ValueError):
            raise InputError(path, f"image {im['id']}: width/height are not integers") from None
    best: dict[int, int] = {}
    for a, ann in enumerate(doc.get("annotations", [])):
        if not isinstance(ann, dict) or ann.get("category_id", cat.get("id")) != cat.get("id"):
            continue
        kp = ann.get("keypoints")
        if not isinstance(kp, list) or len(kp) != 3 * p:
            raise InputError(
                path, f"annotation {ann.get('id', a)}: keypoints must hold 3 x {p} numbers, "
                f"got {len(kp) if isinstance(kp, list) else type(kp).__name__}"
            )
        image_id = int(ann.get("image_id", -1))
        if image_id not in pos:
            raise InputError(path, f"annotation {ann.get('id', a)}: unknown image_id {image_id}")
        count = sum(1 for f in kp[2::3] if f)
        prev = best.get(image_id)
        if prev is not None and prev >= count:
            continue
        best[image_id] = count
        i, j = pos[image_id]
        try:
            arr = np.asarray(kp, np.float64).reshape(p, 3)
        except (TypeError, ValueError):
            raise InputError(path, f"annotation {ann.get('id', a)}: keypoints are not all numbers") from None
        flags = arr[:, 2].astype(np.int8)
        if not np.isin(flags, (0, 1, 2)).all():
            raise InputError(path, f"annotation {ann.get('id', a)}: visibility flags must be 0, 1 or 2")
        visibility[i, j] = flags
        W[i, j] = np.where((flags > 0)[:, None], arr[:, :2], np.nan)
        if likelihood is not None and "mbw_likelihood" in ann:
            lk = ann["mbw_likelihood"]
            if not isinstance(lk, list) or len(lk) != p:
                raise InputError(path, f"annotation {ann.get('id', a)}: mbw_likelihood must hold {p} values")
            likelihood[i, j] = [np.nan if x is None else float(x) for x in lk]
        if manual is not None:
            manual[i, j] = bool(ann.get("mbw_manual", False))
        bbox = ann.get("bbox")
        if isinstance(bbox, list) and len(bbox) == 4:
            x, y, bw, bh = (float(b) for b in bbox)
            boxes[i, j] = (x, y, x + bw, y + bh)
    return CocoKeypoints(
        W=W, visibility=visibility, skeleton=skeleton, file_names=file_names,
        image_sizes=sizes, boxes=boxes, view_names=view_names, likelihood=likelihood, manual=manual,
        paired=paired, images=where,
    )


def read_coco_views(path: str | os.PathLike, images_root: str | os.PathLike | None = None):
    """A COCO file as :class:`~mbw.io.interchange.MultiViewKeypoints`: each view's frames are the
    images of the folder its ``file_name`` entries are in (under ``images_root``, default the
    JSON's folder; else the folder ``info.mbw_images`` records), in natural order, so a file that
    lists only the labeled images still places every label on its frame; a view whose recorded
    images are a video gets the frame numbers of its file names. Samples are manual unless the
    file says otherwise (``mbw_manual``).
    """
    from mbw.io.frames import ImageFolderSource
    from mbw.io.interchange import MultiViewKeypoints

    path = Path(path)
    coco = read_coco(path, strict=False)
    root = Path(images_root) if images_root is not None else path.parent
    n, v, p, _ = coco.W.shape
    per_view: list[np.ndarray] = []
    videos: list[Path | None] = []
    for j in range(v):
        parents = {str(Path(f).parent) for f in coco.file_names[j] if f}
        folder = root / parents.pop() if len(parents) == 1 else None
        recorded = (coco.images or [None] * v)[j] or {}
        if (folder is None or not folder.is_dir()) and recorded.get("kind") == "folder" \
                and Path(str(recorded.get("path"))).is_dir():
            folder = Path(str(recorded["path"]))
        if (folder is None or not folder.is_dir()) and recorded.get("kind") == "video" \
                and Path(str(recorded.get("path"))).is_file():
            videos.append(Path(str(recorded["path"])))
            per_view.append(np.asarray([frame_number(f, str(path)) if f else -1 for f in coco.file_names[j]]))
            continue
        if folder is None or not folder.is_dir():
            if not coco.paired:
                raise InputError(path, f"view {coco.view_names[j]}: its image folder is not under {root} (give "
                                 "--images DIR), and the views list different images without frame numbers")
            videos.append(None)
            per_view.append(np.arange(n))
            continue
        files = [f.name for f in ImageFolderSource(folder).files]
        pos = {name: i for i, name in enumerate(files)}
        found: list[int] = []
        for f in coco.file_names[j]:
            if not f:  # no image of this view at this frame (views list different images)
                found.append(-1)
                continue
            if Path(f).name not in pos:
                raise InputError(path, f"image {f} is not in {folder}")
            found.append(pos[Path(f).name])
        videos.append(folder)
        per_view.append(np.asarray(found))
    m = max(int(r.max()) + 1 for r in per_view)
    W = np.full((m, v, p, 2), np.nan, np.float32)
    lik = np.full((m, v, p), np.nan, np.float32)
    manual = np.zeros((m, v), bool)
    present = np.all(np.isfinite(coco.W), axis=-1)
    src_lik = coco.likelihood if coco.likelihood is not None else np.where(present, 1.0, np.nan).astype(np.float32)
    src_manual = coco.manual if coco.manual is not None else np.any(present, axis=-1)
    for j, rows in enumerate(per_view):
        has = rows >= 0
        W[rows[has], j], lik[rows[has], j] = coco.W[has, j], src_lik[has, j]
        manual[rows[has], j] = src_manual[has, j]
    return MultiViewKeypoints(view_names=coco.view_names, W=W, skeleton=coco.skeleton, manual=manual,
                              likelihood=lik, videos=videos, source=str(path))


def write_coco_views(kp, path: str | os.PathLike) -> Path:
    """Write :class:`~mbw.io.interchange.MultiViewKeypoints` as one COCO file. Image names are the
    view's own image files where it is a frame folder, else ``<view>/<frame:06d>.png``; where the
    images are (each view's frame folder or video) is in ``info.mbw_images``."""
    from mbw.io.frames import ImageFolderSource, open_source

    names, sizes, where = [], [], []
    for k, video in enumerate(kp.videos):
        src = open_source(video) if video is not None and Path(video).exists() else None
        where.append(None if src is None else {"path": str(Path(video).resolve()),
                                               "kind": "folder" if isinstance(src, ImageFolderSource) else "video"})
        if isinstance(src, ImageFolderSource):
            files = [f"{kp.view_names[k]}/{f.name}" for f in src.files]
            names.append([files[i + kp.offsets[k]] if i + kp.offsets[k] < len(files) else
                          f"{kp.view_names[k]}/{i + kp.offsets[k]:06d}.png" for i in range(kp.num_frames)])
        else:
            names.append([f"{kp.view_names[k]}/{i + kp.offsets[k]:06d}.png" for i in range(kp.num_frames)])
        sizes.append(src.size if src is not None else (0, 0))
    write_coco(path, kp.W, kp.skeleton, names, np.asarray(sizes), view_names=kp.view_names,
               likelihood=kp.likelihood, manual=kp.manual, info={"mbw_images": where})
    return Path(path)

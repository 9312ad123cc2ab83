"""Tests for COCO keypoints JSON reading/writing (mbw.io.coco)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.io.coco import read_coco, write_coco
from mbw.skeleton import Skeleton

SKEL = Skeleton(names=("nose", "l_eye", "r_eye", "tail"), bones=((0, 1), (0, 2), (0, 3)), pairs=((1, 2),))


def _data(n: int = 3, v: int = 2, seed: int = 0) -> tuple[np.ndarray, np.ndarray, list[list[str]]]:
    rng = np.random.default_rng(seed)
    W = rng.uniform(0, 100, (n, v, 4, 2)).astype(np.float32)
    W[0, 1] = np.nan  # unlabeled sample: image but no annotation
    W[1, 0, 3] = np.nan  # missing joint
    visible = rng.uniform(size=(n, v, 4)) > 0.3
    names = [[f"CAM_{j + 1}/{i:04d}.jpg" for i in range(n)] for j in range(v)]
    return W, visible, names


def test_round_trip(tmp_path: Path) -> None:
    W, visible, names = _data()
    boxes = np.array([[[0, 0, 50, 60]] * 2] * 3, np.float32)
    path = tmp_path / "coco.json"
    write_coco(path, W, SKEL, names, [(640, 480), (320, 240)], boxes=boxes, visible=visible)
    doc = json.loads(path.read_text())
    assert doc["categories"][0]["skeleton"] == [[1, 2], [1, 3], [1, 4]]  # 1-based
    assert len(doc["images"]) == 6 and len(doc["annotations"]) == 5
    ann = doc["annotations"][0]
    assert len(ann["keypoints"]) == 12 and ann["bbox"] == [0.0, 0.0, 50.0, 60.0] and ann["area"] == 3000.0
    got = read_coco(path)
    np.testing.assert_array_equal(got.W, W)
    present = np.isfinite(W).all(-1)
    np.testing.assert_array_equal(got.visibility, np.where(present, np.where(visible, 2, 1), 0))
    assert got.skeleton == SKEL
    assert got.file_names == names and got.view_names == ["CAM_1", "CAM_2"]
    np.testing.assert_array_equal(got.image_sizes[2], [[640, 480], [320, 240]])
    assert np.isnan(got.boxes[0, 1]).all()
    np.testing.assert_array_equal(got.boxes[1, 0], [0, 0, 50, 60])


def test_default_box_is_keypoint_extent(tmp_path: Path) -> None:
    W, _, names = _data()
    write_coco(tmp_path / "c.json", W, SKEL, names, [(100, 100)] * 2)
    got = read_coco(tmp_path / "c.json")
    m = np.isfinite(W[1, 0]).all(-1)
    np.testing.assert_allclose(got.boxes[1, 0], [*W[1, 0, m].min(0), *W[1, 0, m].max(0)], rtol=1e-6)
    assert (got.visibility[np.isfinite(W).all(-1)] == 2).all()


def test_foreign_coco_file_grouped_by_folder(tmp_path: Path) -> None:
    """A COCO file not written by mbw: views from folders, frames by natural file order."""
    doc = {
        "images": [
            {"id": 7, "file_name": "CAM_2/img10.jpg", "width": 10, "height": 10},
            {"id": 3, "file_name": "CAM_1/img2.jpg", "width": 10, "height": 10},
            {"id": 4, "file_name": "CAM_1/img10.jpg", "width": 10, "height": 10},
            {"id": 5, "file_name": "CAM_2/img2.jpg", "width": 10, "height": 10},
        ],
        "annotations": [
            {"id": 1, "image_id": 4, "category_id": 1, "keypoints": [1, 2, 2, 0, 0, 0], "bbox": [0, 0, 5, 5]},
            {"id": 2, "image_id": 4, "category_id": 1, "keypoints": [1, 2, 2, 3, 4, 1]},  # more joints wins
        ],
        "categories": [{"id": 1, "name": "x", "keypoints": ["a", "b"], "skeleton": [[1, 2]]}],
    }
    path = tmp_path / "foreign.json"
    path.write_text(json.dumps(doc))
    got = read_coco(path)
    assert got.view_names == ["CAM_1", "CAM_2"]
    assert got.file_names == [["CAM_1/img2.jpg", "CAM_1/img10.jpg"], ["CAM_2/img2.jpg", "CAM_2/img10.jpg"]]
    np.testing.assert_array_equal(got.W[1, 0], [[1, 2], [3, 4]])
    np.testing.assert_array_equal(got.visibility[1, 0], [2, 1])
    assert np.isnan(got.W[0]).all() and got.skeleton.bones == ((0, 1),)


@pytest.mark.parametrize(
    "doc,problem",
    [
        ("{not json", "not a readable JSON"),
        ({"images": []}, "needs 'images' and 'categories'"),
        ({"images": [], "categories": []}, "expected one keypoint category, found 0"),
        ({"images": [], "categories": [{"id": 1, "keypoints": ["a"]}]}, "no images"),
        (
            {
                "images": [{"id": 1, "file_name": "a/first.jpg"}, {"id": 2, "file_name": "b/first.jpg"},
                           {"id": 3, "file_name": "b/second.jpg"}],
                "categories": [{"id": 1, "keypoints": ["a"]}],
            },
            "the views (image folders) list different numbers of images (a: 1, b: 2) and the file names carry no "
            "frame numbers",
        ),
        (
            {
                "images": [{"id": 1, "file_name": "1.jpg"}],
                "annotations": [{"id": 9, "image_id": 1, "category_id": 1, "keypoints": [1, 2]}],
                "categories": [{"id": 1, "keypoints": ["a"]}],
            },
            "annotation 9: keypoints must hold 3 x 1 numbers, got 2",
        ),
        (
            {
                "images": [{"id": 1, "file_name": "1.jpg"}],
                "annotations": [{"id": 9, "image_id": 5, "category_id": 1, "keypoints": [1, 2, 2]}],
                "categories": [{"id": 1, "keypoints": ["a"]}],
            },
            "unknown image_id 5",
        ),
        (
            {
                "images": [{"id": 1, "file_name": "1.jpg"}],
                "annotations": [{"id": 9, "image_id": 1, "category_id": 1, "keypoints": [1, 2, 7]}],
                "categories": [{"id": 1, "keypoints": ["a"]}],
            },
            "visibility flags must be 0, 1 or 2",
        ),
        (
            {
                "images": [{"id": 1, "file_name": "1.jpg"}],
                "annotations": [{"id": 9, "image_id": 1, "category_id": 1, "keypoints": ["x", 2, 2]}],
                "categories": [{"id": 1, "keypoints": ["a"]}],
            },
            "keypoints are not all numbers",
        ),
        (
            {"images": [{"id": 1, "file_name": "1.jpg"}],
             "categories": [{"id": 1, "keypoints": ["a", "b"], "skeleton": [[1, 5]]}]},
            "invalid category",
        ),
    ],
)
def test_malformed(tmp_path: Path, doc: object, problem: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(InputError) as e:
        read_coco(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(path)) and problem in msg


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="file not found"):
        read_coco(tmp_path / "nope.json")


def test_views_round_trip_with_likelihood_and_manual_flags(tmp_path: Path) -> None:
    from mbw.io.coco import read_coco_views, write_coco_views

    from .conftest import assert_same_labels, frame_folders, make_keypoints

    kp = make_keypoints(frame_folders(tmp_path, ["top", "side"]))
    write_coco_views(kp, tmp_path / "labels.json")
    back = read_coco_views(tmp_path / "labels.json")
    assert back.view_names == ["top", "side"] and back.videos == kp.videos
    assert_same_labels(kp, back)
    assert back.skeleton == kp.skeleton


def test_views_of_a_file_listing_only_labeled_images(tmp_path: Path) -> None:
    """A plain COCO file (no mbw fields) that lists two images per view: each label lands on its
    image's position in the view's folder."""
    from mbw.io.coco import read_coco_views

    from .conftest import frame_folders

    frame_folders(tmp_path / "imgs", ["cam_a", "cam_b"], n=10)
    W = np.random.default_rng(0).uniform(0, 60, (2, 2, 3, 2))
    names = [["cam_a/img004.png", "cam_a/img008.png"], ["cam_b/img004.png", "cam_b/img008.png"]]
    write_coco(tmp_path / "plain.json", W, SKEL if SKEL.num_joints == 3 else Skeleton.generic(3), names, [(64, 64)] * 2)
    back = read_coco_views(tmp_path / "plain.json", images_root=tmp_path / "imgs")
    assert back.num_frames == 9 and back.manual[[4, 8]].all() and back.manual.sum() == 4
    np.testing.assert_allclose(back.W[8, 1], W[1, 1], rtol=1e-6)


def _foreign(names: dict[str, list[str]], keypoints=("nose", "left_eye", "right_eye")) -> dict:
    """A COCO file as other tools write it: views by image folder, some images labeled."""
    images, anns = [], []
    for view, files in names.items():
        for f in files:
            images.append({"id": len(images) + 1, "file_name": f"{view}/{f}", "width": 16, "height": 16})
            n = int("".join(c for c in f if c.isdigit()) or 0)
            anns.append({"id": len(anns) + 1, "image_id": len(images), "category_id": 1,
                         "keypoints": [n, 1, 2, n, 2, 2, n, 3, 2]})
    return {"images": images, "annotations": anns,
            "categories": [{"id": 1, "name": "mouse", "keypoints": list(keypoints), "skeleton": [[1, 2]]}]}


def test_views_with_different_labeled_counts_pair_by_frame_number(tmp_path: Path) -> None:
    """cam1 labels frames 5, 10, 20 and cam2 frames 5, 20: no refusal, and frame 20 of cam2 is
    paired with frame 20 of cam1 (not with its second image, frame 10)."""
    from mbw.io.coco import read_coco_views

    from .conftest import frame_folders

    path = tmp_path / "coco.json"
    path.write_text(json.dumps(_foreign({"cam1": ["img0005.png", "img0010.png", "img0020.png"],
                                         "cam2": ["img0005.png", "img0020.png"]})))
    got = read_coco(path)
    assert got.view_names == ["cam1", "cam2"] and got.W.shape[:2] == (3, 2)
    np.testing.assert_array_equal(got.W[2, :, 0], [[20, 1], [20, 1]])
    assert np.isnan(got.W[1, 1]).all()
    # with the image folders: each label on its own image
    for folder in frame_folders(tmp_path, ["cam1", "cam2"], n=30):
        for f in folder.iterdir():
            f.rename(folder / f"img{int(f.stem[3:]):04d}.png")
    kp = read_coco_views(path)
    assert kp.num_frames == 21 and kp.manual[:, 0].sum() == 3 and kp.manual[:, 1].sum() == 2
    np.testing.assert_array_equal(kp.W[20, 1, 0], [20, 1])
    assert kp.skeleton.pairs == ((1, 2),)  # left_eye/right_eye, from the names


def test_views_without_frame_numbers_and_different_counts(tmp_path: Path) -> None:
    from mbw.io.coco import read_coco_views

    from .conftest import frame_folders

    path = tmp_path / "coco.json"
    path.write_text(json.dumps(_foreign({"a": ["first.png", "second.png"], "b": ["first.png"]})))
    with pytest.raises(InputError, match=r"coco.json: view a: its image folder is not under"):
        read_coco_views(path)
    folders = frame_folders(tmp_path, ["a", "b"], n=3)
    for d in folders:
        for f, name in zip(sorted(d.iterdir()), ["first.png", "second.png", "third.png"]):
            f.rename(d / name)
    kp = read_coco_views(path)  # the folders place each image
    assert kp.manual[:, 0].tolist() == [True, True] and kp.manual[:, 1].tolist() == [True, False]


def test_export_records_where_the_images_are(tmp_path: Path) -> None:
    """A COCO file mbw wrote, moved elsewhere, still finds each view's frame folder or video."""
    import shutil

    from mbw.io.coco import read_coco_views, write_coco_views
    from mbw.io.video import write_video

    from .conftest import frame_folders, make_keypoints

    folder = frame_folders(tmp_path / "frames", ["top"])[0]
    video = write_video(tmp_path / "side.mp4", [np.full((64, 64, 3), 9 * i, np.uint8) for i in range(12)])
    kp = make_keypoints([folder, video])
    write_coco_views(kp, tmp_path / "out" / "labels.json")
    doc = json.loads((tmp_path / "out" / "labels.json").read_text())
    assert doc["info"]["mbw_images"] == [{"path": str(folder.resolve()), "kind": "folder"},
                                         {"path": str(video.resolve()), "kind": "video"}]
    moved = tmp_path / "elsewhere" / "labels.json"
    moved.parent.mkdir()
    shutil.copy(tmp_path / "out" / "labels.json", moved)
    back = read_coco_views(moved)
    assert back.videos == [folder.resolve(), video.resolve()]
    np.testing.assert_array_equal(back.W, kp.W)

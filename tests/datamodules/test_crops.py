"""The crop dataset: items map back to image pixels, augmentation keeps keypoints on their content."""

import numpy as np
import pytest
import torch

from mbw.boxes import tight_boxes
from mbw.codecs.crops import apply_affine, augment_matrix
from mbw.codecs.heatmaps import HeatmapCodec, decode_heatmaps
from mbw.datamodules.crops import KeypointCropDataset
from mbw.io.frames import ArraySource
from mbw.sequence import MultiViewSequence
from mbw.skeleton import Skeleton

COLOURS = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0]], np.uint8)




def dotted_scene(n: int = 3, size: tuple[int, int] = (160, 120), radius: int = 6, seed: int = 0):
    """Frames with one coloured dot per joint (colour j for joint j) on a grey background."""
    rng = np.random.default_rng(seed)
    w, h = size
    W = np.empty((n, 1, len(COLOURS), 2), np.float32)
    frames = []
    yy, xx = np.mgrid[:h, :w]
    for i in range(n):
        img = np.full((h, w, 3), 128, np.uint8)
        while True:  # dots well apart, so each keypoint has its own colour around it
            pts = rng.uniform([30, 25], [w - 30, h - 25], (len(COLOURS), 2))
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
            if d.min() > 4 * radius:
                break
        for j, (x, y) in enumerate(pts):
            img[(xx - x) ** 2 + (yy - y) ** 2 <= radius**2] = COLOURS[j]
        W[i, 0] = pts
        frames.append(img)
    return MultiViewSequence([ArraySource(f) for f in [frames]]), W


def nearest_colour(rgb: np.ndarray) -> int:
    return int(np.argmin(((COLOURS.astype(float) - rgb) ** 2).sum(-1)))


def test_items_map_back_to_image_pixels():
    seq, W = dotted_scene()
    box = tight_boxes(W)
    ds = KeypointCropDataset(seq, np.array([[0, 0], [2, 0]]), W, box, codec=HeatmapCodec(64, 16, 1.5))
    item = ds[1]
    assert item["image"].shape == (3, 64, 64) and item["image"].dtype == torch.float32
    assert item["heatmap"].shape == (4, 16, 16) and (item["weight"] == 1).all()
    back = apply_affine(item["affine"].double().numpy(), item["keypoints"].double().numpy())
    assert np.allclose(back, W[2, 0], atol=1e-3)
    # the heatmap peaks are at the keypoints
    xy, _ = decode_heatmaps(item["heatmap"])
    assert torch.allclose(xy, ds.codec.to_heatmap(item["keypoints"]), atol=1e-2)
    for j in range(4):
        u, v = np.round(item["keypoints"][j].numpy()).astype(int)
        assert nearest_colour(item["image"][:, v, u].numpy() * 255) == j
    assert item["frame"] == 2 and item["view"] == 0 and not item["augmented"]


def test_missing_joints_weigh_zero_and_nan_box_falls_back():
    seq, W = dotted_scene(n=1)
    W[0, 0, 2] = np.nan
    box = np.full((1, 1, 4), np.nan, np.float32)
    ds = KeypointCropDataset(seq, np.array([[0, 0]]), W, box, codec=HeatmapCodec(64, 16))
    item = ds[0]
    assert item["weight"].tolist() == [1, 1, 0, 1]
    assert item["heatmap"][2].abs().max() == 0
    # box from the finite targets: the keypoints lie well inside the crop
    assert (item["keypoints"][[0, 1, 3]] > 5).all() and (item["keypoints"][[0, 1, 3]] < 59).all()
    # inference without targets or boxes: the whole image
    inf = KeypointCropDataset(seq, np.array([[0, 0]]), None, box, codec=HeatmapCodec(64, 16), num_joints=4)
    corners = apply_affine(inf[0]["affine"].double().numpy(), np.array([[-0.5, -0.5], [63.5, 63.5]]))
    assert np.allclose(corners[:, 0], [-0.5, 159.5]) and inf[0]["weight"].sum() == 0  # no margin


def test_augmentation_keeps_keypoints_on_their_content_and_flip_swaps_pairs():
    seq, W = dotted_scene(n=2)
    box = tight_boxes(W)
    skel = Skeleton(names=("lf", "rf", "lh", "rh"), pairs=((0, 1), (2, 3)))
    ds = KeypointCropDataset(
        seq,
        np.array([[0, 0], [1, 0]]),
        W,
        box,
        codec=HeatmapCodec(64, 16),
        augment=True,
        skeleton=skel,
        seed=3,
    )
    perm = skel.flip_permutation()
    seen_flip = seen_plain = 0
    for _ in range(12):
        for i in range(2):
            item = ds[i]
            A = item["affine"].double().numpy()
            flipped = np.linalg.det(A[:, :2]) < 0
            seen_flip += flipped
            seen_plain += not flipped
            for j in range(4):
                if item["weight"][j] == 0:
                    continue
                u, v = np.round(item["keypoints"][j].numpy()).astype(int)
                expect = perm[j] if flipped else j
                assert nearest_colour(item["image"][:, v, u].numpy() * 255) == expect
            assert item["augmented"]
    assert seen_flip and seen_plain  # both cases exercised
    # successive draws of the same item differ (fresh augmentation every epoch)
    assert not torch.equal(ds[0]["image"], ds[0]["image"])


def test_no_flip_without_pairs():
    rng = np.random.default_rng(0)
    for _ in range(20):
        M, flipped = augment_matrix(rng, 64, flip_prob=0.0)
        assert not flipped and np.linalg.det(M[:2, :2]) > 0
    seq, W = dotted_scene(n=1)
    ds = KeypointCropDataset(
        seq,
        np.array([[0, 0]]),
        W,
        tight_boxes(W),
        codec=HeatmapCodec(64, 16),
        augment=True,
        skeleton=Skeleton.generic(4),
    )
    assert all(np.linalg.det(ds[0]["affine"].numpy()[:, :2]) > 0 for _ in range(10))


def test_works_with_a_real_sequence(tmp_path):
    import cv2

    seq, W = dotted_scene(n=2)
    for v in range(1):
        (tmp_path / f"CAM_{v + 1}").mkdir()
        for i in range(2):
            cv2.imwrite(str(tmp_path / f"CAM_{v + 1}" / f"{i:04d}.png"), seq.frame(v, i)[..., ::-1])
    real = MultiViewSequence.from_folder(tmp_path)
    ds = KeypointCropDataset(real, np.array([[1, 0]]), W, tight_boxes(W), codec=HeatmapCodec(64, 16))
    ref = KeypointCropDataset(seq, np.array([[1, 0]]), W, tight_boxes(W), codec=HeatmapCodec(64, 16))
    assert torch.allclose(ds[0]["image"], ref[0]["image"])


@pytest.mark.parametrize("workers", [0])
def test_collates_into_batches(workers):
    seq, W = dotted_scene(n=3)
    ds = KeypointCropDataset(
        seq, np.array([[0, 0], [1, 0], [2, 0]]), W, tight_boxes(W), codec=HeatmapCodec(32, 8)
    )
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=3, num_workers=workers)))
    assert batch["image"].shape == (3, 3, 32, 32) and batch["affine"].shape == (3, 2, 3)
    assert batch["frame"].tolist() == [0, 1, 2] and batch["augmented"].dtype == torch.bool


class _CountingFrames:
    """A sequence that counts its frame reads."""

    def __init__(self, seq) -> None:
        self.seq, self.reads = seq, 0

    def image_size(self, view):
        return self.seq.image_size(view)

    def frame(self, view, index):
        self.reads += 1
        return self.seq.frame(view, index)


def test_frame_cache_decodes_each_frame_once_and_gives_the_same_crops():
    import pickle

    from mbw.datamodules.crops import FrameCache

    seq, W = dotted_scene(n=3)
    samples = np.array([[0, 0], [1, 0], [2, 0]] * 4)
    counting = _CountingFrames(seq)
    cache = FrameCache(counting, max_bytes=10 * 2**20)
    cached = KeypointCropDataset(cache, samples, W, tight_boxes(W), codec=HeatmapCodec(32, 8), augment=True,
                                 seed=3)
    plain = KeypointCropDataset(seq, samples, W, tight_boxes(W), codec=HeatmapCodec(32, 8), augment=True, seed=3)
    for _ in range(2):  # two epochs' draws
        for i in range(len(samples)):
            a, b = cached[i], plain[i]
            assert torch.equal(a["image"], b["image"]) and torch.equal(a["heatmap"], b["heatmap"])
    assert counting.reads == 3 and len(cache) == 3
    assert not cache.frame(0, 1).flags.writeable  # shared by every crop of the frame: read-only
    assert len(pickle.loads(pickle.dumps(cache))) == 0  # a spawned worker starts empty

    small = FrameCache(counting, max_bytes=seq.frame(0, 0).nbytes)  # room for one frame
    for i in (0, 1, 0, 1):
        small.frame(0, i)
    assert len(small) == 1 and counting.reads == 3 + 3  # frame 1 is read every time, frame 0 once

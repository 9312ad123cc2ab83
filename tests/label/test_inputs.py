"""The recording checks of ``mbw label``: complete JPEG/PNG files pass, truncated or foreign ones
are named."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mbw.errors import InputError
from mbw.label.inputs import check_image_file, open_recording


@pytest.mark.parametrize("ext", [".jpg", ".png"])
def test_complete_and_truncated_images(tmp_path, ext) -> None:
    img = (np.arange(48 * 64 * 3) % 251).astype(np.uint8).reshape(48, 64, 3)
    data = cv2.imencode(ext, img)[1].tobytes()
    good = tmp_path / f"good{ext}"
    good.write_bytes(data)
    check_image_file(good)
    cut = tmp_path / f"cut{ext}"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated") as e:
        check_image_file(cut)
    assert str(cut) in str(e.value)
    other = tmp_path / f"text{ext}"
    other.write_text("hello")
    with pytest.raises(InputError, match="not a JPEG or PNG"):
        check_image_file(other)


def test_open_recording(root) -> None:
    seq = open_recording(root)
    assert seq.view_names == ["CAM_1", "CAM_2"] and seq.num_frames == 40

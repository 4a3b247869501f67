"""mocap.io.images.read_image: decodes what OpenCV decodes, and turns a damaged file into a one-line reason
instead of the C decoders' messages on stderr."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocap.io.images import MAX_IMAGE_BYTES, read_image


@pytest.fixture
def png_bytes():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (60, 80), dtype=np.uint8)
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return img, bytearray(buf.tobytes())


def test_round_trip_grey_and_16_bit(tmp_path, png_bytes):
    img, data = png_bytes
    p = tmp_path / "a.png"
    p.write_bytes(bytes(data))
    out, reason = read_image(p)
    assert reason == "" and out.dtype == np.uint8
    np.testing.assert_array_equal(out, img)
    deep = (img.astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "b.png"), deep)
    out, _ = read_image(tmp_path / "b.png", cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, deep)


def test_same_pixels_as_imread(tmp_path):
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "c.jpg"), img)
    out, _ = read_image(tmp_path / "c.jpg")
    np.testing.assert_array_equal(out, cv2.imread(str(tmp_path / "c.jpg"), cv2.IMREAD_GRAYSCALE))


@pytest.mark.parametrize("damage", ["crc", "truncated", "junk", "empty"])
def test_damaged_file_gives_a_reason_and_prints_nothing(tmp_path, png_bytes, capfd, damage):
    _, data = png_bytes
    if damage == "crc":
        data[40] ^= 0xFF  # inside the first IDAT chunk: libpng reports it on stderr
    elif damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "junk":
        data = bytearray(b"\x00\x01not an image at all" * 10)
    else:
        data = bytearray()
    p = tmp_path / "bad.png"
    p.write_bytes(bytes(data))
    capfd.readouterr()
    img, reason = read_image(p)
    out, err = capfd.readouterr()
    assert img is None
    assert reason and "\n" not in reason and len(reason) <= 200
    assert out == "" and err == "", err
    if damage == "crc":
        assert "png" in reason.lower() or "IDA" in reason


def test_missing_file_and_size_guard(tmp_path, monkeypatch):
    img, reason = read_image(tmp_path / "nope.png")
    assert img is None and "No such file" in reason
    p = tmp_path / "big.png"
    p.write_bytes(b"\x89PNG" + b"\x00" * 100)
    monkeypatch.setattr("mocap.io.images.MAX_IMAGE_BYTES", 50)
    img, reason = read_image(p)
    assert img is None and "more than an image may have" in reason
    assert MAX_IMAGE_BYTES >= 1 << 30


def test_stderr_restored_after_a_read(tmp_path, png_bytes, capfd):
    _, data = png_bytes
    data[40] ^= 0xFF
    (tmp_path / "bad.png").write_bytes(bytes(data))
    read_image(tmp_path / "bad.png")
    import os
    os.write(2, b"still here\n")
    assert capfd.readouterr().err == "still here\n"

"""Image files (PNG, TIFF, BMP, JPEG) decoded by OpenCV, quietly: the C decoders write their complaints
about a damaged file (``libpng error: IDAT: CRC error``, ``Corrupt JPEG data: ...``, OpenCV's own
``[ WARN:0] ...`` lines) straight to file descriptor 2, which would break the one-line error rule of the
commands. Here they are captured and become the reason of the error instead.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["read_image", "MAX_IMAGE_BYTES"]

MAX_IMAGE_BYTES = 1 << 30  # 1 GiB: far above any camera frame; a bigger "image" is refused unread


@contextmanager
def _captured_fd2():
    """Send what is written to file descriptor 2 into a temporary file for the duration; yields a
    callable returning the captured text. Meant for the short, single-threaded decode call (another
    thread writing to stderr meanwhile would be captured too)."""
    try:
        sys.stderr.flush()
    except (AttributeError, OSError, ValueError):
        pass
    with tempfile.TemporaryFile() as tmp:
        saved = os.dup(2)
        try:
            os.dup2(tmp.fileno(), 2)
            yield lambda: (tmp.seek(0), tmp.read().decode("utf-8", "replace"))[1]
        finally:
            os.dup2(saved, 2)
            os.close(saved)


# OpenCV's log prefix: "[ WARN:0@0.160] global grfmt_png.cpp:792 readFromStreamOrBuffer " (the time
# stamp and the source location say nothing to a user and would make messages differ run to run)
_CV_LOG_PREFIX = re.compile(r"^\[\s*[A-Z]+:[^\]]*\]\s*(global\s+)?(\S+\.(cpp|hpp|h):\d+\s+\S+\s+)?")


def _first_line(text: str) -> str:
    """The decoder's first message, without OpenCV's log prefix, at most 120 characters."""
    lines = [_CV_LOG_PREFIX.sub("", ln.strip()) for ln in text.splitlines() if ln.strip()]
    lines = [ln for ln in lines if ln]
    return lines[0][:120] if lines else ""


def _cv_reason(e) -> str:
    """The short reason of a cv2.error (its ``err`` text, else the last line), at most 120 characters."""
    text = str(getattr(e, "err", "") or e).strip().splitlines()
    reason = text[-1].strip() if text else "OpenCV error"
    if "CV_IO_MAX_IMAGE_PIXELS" in reason:
        return "its header declares more pixels than OpenCV reads (CV_IO_MAX_IMAGE_PIXELS)"
    return reason[:120]


def read_image(path, flags: int | None = None) -> tuple[np.ndarray | None, str]:
    """Decode the image file ``path``: ``(image, "")``, or ``(None, reason)`` where it cannot be read.

    ``flags``: ``cv2.IMREAD_*`` (default grey, ``cv2.IMREAD_GRAYSCALE``). ``image``: (H, W) or (H, W, C),
    uint8 or uint16 as stored. The reason is one short line (the OS error, the decoder's own message, or
    that the bytes are no image format OpenCV reads). Nothing is printed."""
    import cv2

    if flags is None:
        flags = cv2.IMREAD_GRAYSCALE
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_IMAGE_BYTES:
            return None, f"{size} bytes, more than an image may have ({MAX_IMAGE_BYTES})"
        data = np.fromfile(p, np.uint8)
    except OSError as e:
        return None, e.strerror or type(e).__name__
    if data.size == 0:
        return None, "empty file"
    with _captured_fd2() as captured:
        try:
            img = cv2.imdecode(data, flags)
            err = ""
        except (cv2.error, MemoryError) as e:  # e.g. a header declaring more pixels than OpenCV allocates
            img, err = None, (_cv_reason(e) if isinstance(e, cv2.error) else "too large to decode")
        said = _first_line(captured())
    if img is None or img.size == 0:
        return None, err or said or "not a PNG/TIFF/BMP/JPEG file?"
    return img, ""

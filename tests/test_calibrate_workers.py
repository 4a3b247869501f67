"""Board detection in worker processes gives exactly what one process gives (and does not deadlock when
the caller already runs JAX and OpenCV threads)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap.calibrate.boards import parse_board
from mocap.calibrate.detect import detect_all

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data" / "session"


@pytest.mark.skipif(not (SAMPLE / "calibration" / "images").is_dir(), reason="bundled sample session absent")
def test_detection_in_workers_matches_one_process():
    import jax.numpy as jnp

    jnp.ones(3).sum().block_until_ready()  # JAX's threads are running in this process, as under `mocap run`
    spec = parse_board("charuco:7x5:0.16:0.12:DICT_4X4_50")
    images = SAMPLE / "calibration" / "images"
    one = detect_all(images, spec, cameras=["cam01", "cam02"], workers=1)
    two = detect_all(images, spec, cameras=["cam01", "cam02"], workers=2)
    assert list(one) == list(two) == ["cam01", "cam02"]
    for cam in one:
        a, b = one[cam], two[cam]
        assert a.images == b.images and a.skipped == b.skipped and len(a.views) == len(b.views) > 0
        for va, vb in zip(a.views, b.views, strict=True):
            assert va.name == vb.name
            np.testing.assert_array_equal(va.ids, vb.ids)
            np.testing.assert_array_equal(va.xy, vb.xy)

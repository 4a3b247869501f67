"""Intrinsics from real photographs (../shared/data/calibration/checkerboard-4x7-60mm: two 1088x1920
video cameras, seven photos each) against the Qualisys calibration of the same cameras."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from mocap.calibrate import CalibrateOptions, calibrate


def _qualisys_fx(path) -> dict[str, tuple[float, float, float]]:
    """{serial: (fx, cx, cy)} px: the .qca intrinsics are in 1/64 pixel."""
    out = {}
    for cam in ET.parse(path).getroot().iter("camera"):
        i = cam.find("intrinsic")
        out[cam.get("serial")] = tuple(float(i.get(k)) / 64.0 for k in ("focalLengthU", "centerPointU",
                                                                         "centerPointV"))
    return out


def test_real_checkerboard_photos(shared_data):
    import re

    from mocap.calibrate.boards import parse_board
    from mocap.calibrate.detect import detect_all
    from mocap.calibrate.pipeline import calibrate_views
    from mocap.errors import MocapError

    folder = shared_data / "calibration" / "checkerboard-4x7-60mm"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    ref = _qualisys_fx(folder / "Calib.qca.txt")
    spec = parse_board("checkerboard:4x7:0.06")
    det = detect_all(folder, spec, workers=2)
    r = calibrate_views(det, spec, intrinsics_only=True)
    assert [c["name"] for c in r.report["cameras"]] == ["cam01", "cam02"]
    for i, c in enumerate(r.report["cameras"]):
        assert c["images"] == 7
        assert c["views_detected"] >= 6, c
        assert c["intrinsics_rms_px"] < 0.5, c
        fx, cx, cy = ref[c["name"]]
        assert abs(r.rig.K[i, 0, 0] / fx - 1) < 0.01, (c["name"], r.rig.K[i, 0, 0], fx)
        assert tuple(r.rig.sizes[i]) == (1088, 1920)
    assert r.metadata["intrinsics_only"] is True
    # the two cameras' photos were not taken together: no extrinsics, and the error says why
    with pytest.raises(MocapError, match=re.escape("share no board views between groups: cam01 | cam02")):
        calibrate_views(det, spec)


def test_real_photos_through_calibrate(shared_data, tmp_path):
    """The folder entry point on a copy with one photo corrupted: skipped, counted and named."""
    import shutil

    folder = shared_data / "calibration" / "checkerboard-4x7-60mm"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    (tmp_path / "cam01").mkdir()
    for p in sorted((folder / "cam01").glob("*.jpg"))[:5]:
        shutil.copy(p, tmp_path / "cam01" / p.name)
    (tmp_path / "cam01" / "cam01_05_int.jpg").write_bytes(b"\xff\xd8 truncated")
    r = calibrate(tmp_path, "checkerboard:4x7:0.06", intrinsics_only=True,
                  options=CalibrateOptions(workers=2))
    c = r.report["cameras"][0]
    assert c["images"] == 5 and c["views_detected"] == 4
    assert c["skipped"] == {"unreadable": 1} and c["unreadable"] == ["cam01_05_int"]

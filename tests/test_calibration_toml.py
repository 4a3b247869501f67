"""Calibration TOML (anipose / Pose2Sim layout): exact round trip, variants, errors naming table and line."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.camera_model import project_points
from mocap.errors import FormatError, MocapError
from mocap.io.calibration_toml import format_calibration, read_calibration, write_calibration
from mocap.synth.rig import make_rig

GOOD_CAM = """[cam_0]
name = "A"
size = [1920, 1080]
matrix = [[1400.0, 0.0, 960.0], [0.0, 1401.0, 540.0], [0.0, 0.0, 1.0]]
distortions = [-0.1, 0.02, 0.0001, -0.0002, 0.0]
rotation = [0.1, 0.2, 0.3]
translation = [0.5, -0.2, 4.0]
fisheye = false
"""


def same_rig(a, b):
    assert a.names == b.names
    for k in ("sizes", "K", "dist", "rvec", "tvec"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


def write(tmp_path, text, name="calib.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_round_trip_exact_and_deterministic(tmp_path):
    rig = make_rig([-1, -1, 0], [1, 1, 2], n_cameras=12, seed=5)
    meta = {"error": 0.123456789, "adjusted": False, "note": 'a "quoted", ünïcode note', "n": 3,
            "per_camera": [0.1, 0.2], "solver": {"iterations": 12, "converged": True}}
    p = write_calibration(tmp_path / "c.toml", rig, meta)
    back, m = read_calibration(p)
    same_rig(rig, back)
    assert m == {"units": "m", "up": "z", **meta}
    assert list(m)[:3] == ["units", "up", "error"]
    first = p.read_bytes()
    write_calibration(p, back, m)
    assert p.read_bytes() == first
    text = first.decode()
    assert text.startswith('[cam_0]\nname = "cam01"\nsize = [2048, 1088]\n')
    assert "[cam_11]" in text and text.count("fisheye = false") == 12
    with pytest.raises(MocapError, match="already exists"):
        write_calibration(p, rig, overwrite=False)


def test_extreme_floats_round_trip(tmp_path):
    rig = make_rig([0, 0, 0], [1, 1, 1], n_cameras=2, seed=1)
    from mocap.cameras import CameraRig

    dist = rig.dist.copy()
    dist[0] = [1e-300, -5e-324, 1.5e-5, -0.0, 1e16]
    odd = CameraRig(rig.names, rig.sizes, rig.K, dist, rig.rvec, rig.tvec + [1 / 3, 0, 0])
    back, _ = read_calibration(write_calibration(tmp_path / "c.toml", odd))
    same_rig(odd, back)
    assert np.signbit(back.dist[0, 3])


def test_pose2sim_variant_and_unknown_sections(tmp_path):
    text = """# Pose2Sim style
[cam01]
name = "cam01"
size = [ 1920.0, 1080.0]
matrix = [ [ 1500.0, 0.0, 959.5], [ 0.0, 1500.0, 539.5], [ 0.0, 0.0, 1.0]]
distortions = [ -0.05, 0.01, 0.0, 0.0]
rotation = [ 1.2, 0.1, -0.3]
translation = [ 0.2, 1.1, 3.5]
fisheye = false

[something_else]
foo = 1

[cam02]
size = [ 1280, 720]
matrix = [ [ 900, 0, 640], [ 0, 900, 360], [ 0, 0, 1]]
distortions = [ 0.0, 0.0, 0.0, 0.0]
rotation = [ 0.0, 0.0, 0.0]
translation = [ 0.0, 0.0, 5.0]

[metadata]
adjusted = false
error = 0.0
"""
    rig, meta = read_calibration(write(tmp_path, text))
    assert rig.names == ("cam01", "cam02")  # name defaults to the table name
    np.testing.assert_array_equal(rig.sizes, [[1920, 1080], [1280, 720]])
    assert rig.dist.shape == (2, 5) and rig.dist[0, 4] == 0 and rig.dist[0, 0] == -0.05
    assert meta == {"adjusted": False, "error": 0.0}


def test_units_up_and_rotation_matrix(tmp_path):
    rig = make_rig([-1, -1, 0], [1, 1, 2], n_cameras=3, seed=2)
    text = format_calibration(rig)
    mm = text.replace('units = "m"', 'units = "mm"')
    for i in range(3):
        t = rig.tvec[i].tolist()
        mm = mm.replace(f"translation = [{t[0]!r}, {t[1]!r}, {t[2]!r}]",
                        f"translation = [{t[0] * 1000!r}, {t[1] * 1000!r}, {t[2] * 1000!r}]")
    rig_mm, meta = read_calibration(write(tmp_path, mm, "mm.toml"))
    np.testing.assert_allclose(rig_mm.tvec, rig.tvec, rtol=1e-14)
    assert meta["units"] == "mm"
    # a Y-up file: the same cameras seen from a world rotated by -90 degrees about x
    c = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # X_z = c X_y
    R_y = rig.R @ c  # x_cam = R_z X_z = (R_z c) X_y
    from mocap.rotations import quat_from_matrix, quat_to_rotvec

    rv = quat_to_rotvec(quat_from_matrix(R_y))
    yup = text.replace('up = "z"', 'up = "y"')
    for i in range(3):
        r = rig.rvec[i].tolist()
        yup = yup.replace(f"rotation = [{r[0]!r}, {r[1]!r}, {r[2]!r}]", f"rotation = {rv[i].tolist()}")
    rig_y, _ = read_calibration(write(tmp_path, yup, "y.toml"))
    X = np.random.default_rng(0).uniform(-1, 1, (20, 3)) + [0, 0, 1]
    np.testing.assert_allclose(project_points(rig_y, X), project_points(rig, X), atol=1e-9)
    # a 3x3 rotation matrix instead of a Rodrigues vector
    r = rig.rvec[0].tolist()
    mat = text.replace(f"rotation = [{r[0]!r}, {r[1]!r}, {r[2]!r}]", f"rotation = {rig.R[0].tolist()}")
    rig_m, _ = read_calibration(write(tmp_path, mat, "m.toml"))
    np.testing.assert_allclose(rig_m.rvec, rig.rvec, atol=1e-12)


SIZE = "size = [1920, 1080]"
DIST = "distortions = [-0.1, 0.02, 0.0001, -0.0002, 0.0]"
ROT = "rotation = [0.1, 0.2, 0.3]"
TRA = "translation = [0.5, -0.2, 4.0]"


@pytest.mark.parametrize(
    "old, new, match, line",
    [
        (SIZE, 'size = [1920]', r"\[cam_0\] size: expected \[width, height\].*shape \(1,\)", 3),
        (SIZE, 'size = [1920, -5]', r"\[cam_0\] size: expected two positive whole numbers", 3),
        (SIZE, 'size = [1920.5, 1080]', r"size: expected two positive whole numbers", 3),
        ('matrix = [[1400.0, 0.0, 960.0], [0.0, 1401.0, 540.0], [0.0, 0.0, 1.0]]',
         'matrix = [[1400.0, 0.0, 960.0], [0.0, 1401.0, 540.0]]', r"\[cam_0\] matrix: expected a 3x3", 4),
        ('[0.0, 0.0, 1.0]]', '[0.0, 0.0, 2.0]]',
         r"\[cam_0\] matrix: expected \[\[fx,s,cx\],\[0,fy,cy\],\[0,0,1\]\]", 4),
        ('[0.0, 1401.0, 540.0]', '[3.0, 1401.0, 540.0]', r"matrix: expected \[\[fx,s,cx\]", 4),
        ('[0.0, 1401.0, 540.0]', '[0.0, "x", 540.0]', r"matrix: expected a 3x3.*non-numbers", 4),
        ('[0.0, 1401.0, 540.0]', '[0.0, inf, 540.0]', r"\[cam_0\] matrix: non-finite", 4),
        (DIST, 'distortions = [-0.1, 0.02, 0.0001]',
         r"\[cam_0\] distortions: expected 4 or 5 numbers", 5),
        (DIST, 'distortions = [-0.1, 0.02, 0.0001, nan, 0.0]',
         r"distortions: non-finite", 5),
        (ROT, 'rotation = [0.1, true, 0.3]', r"\[cam_0\] rotation: expected a Rodrigues", 6),
        (ROT, 'rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]',
         r"rotation: the 3x3 matrix is not a rotation", 6),
        ('translation = [0.5, -0.2, 4.0]\n', '', r"\[cam_0\] translation: missing", 1),
        (TRA, 'translation = "far"', r"\[cam_0\] translation: expected 3 numbers", 7),
        ("fisheye = false", "fisheye = true", r"camera 'A' \(\[cam_0\]\): fisheye cameras are not", 8),
        ('fisheye = false', 'fisheye = 1', r"\[cam_0\] fisheye: expected true or false", 8),
        ('name = "A"', 'name = 3', r"\[cam_0\] name: expected a non-empty string", 2),
        (SIZE, 'size = [1920, 1080', r"not valid TOML", None),
    ],
)
def test_errors_name_table_field_and_line(tmp_path, old, new, match, line):
    assert old in GOOD_CAM
    p = write(tmp_path, GOOD_CAM.replace(old, new))
    with pytest.raises(FormatError, match=match) as e:
        read_calibration(p)
    if line is not None:
        assert e.value.line == line
    assert str(p) in str(e.value)


def test_toml_syntax_error_line(tmp_path):
    p = write(tmp_path, GOOD_CAM + "\n[cam_1]\nname = \"B\"\nname = \"C\"\n")
    with pytest.raises(FormatError, match="not valid TOML") as e:
        read_calibration(p)
    assert e.value.line == 12


def test_file_level_errors(tmp_path):
    with pytest.raises(FormatError, match="cannot read"):
        read_calibration(tmp_path / "missing.toml")
    with pytest.raises(FormatError, match="no camera tables"):
        read_calibration(write(tmp_path, "[metadata]\nerror = 0.0\n"))
    with pytest.raises(FormatError, match="used twice"):
        read_calibration(write(tmp_path, GOOD_CAM + GOOD_CAM.replace("[cam_0]", "[cam_1]")))
    with pytest.raises(FormatError, match=r"\[metadata\] units") as e:
        read_calibration(write(tmp_path, GOOD_CAM + '[metadata]\nunits = "furlong"\n'))
    assert e.value.line == 10
    with pytest.raises(FormatError, match=r"\[metadata\] up"):
        read_calibration(write(tmp_path, GOOD_CAM + '[metadata]\nup = "x"\n'))
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(FormatError, match="UTF-8"):
        read_calibration(tmp_path / "bin.toml")

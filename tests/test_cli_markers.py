"""`mocap info` and `mocap convert` on marker files (.trc, .c3d)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cli.main import main
from mocap.io.markers_file import read_markers, read_markers_info, write_markers
from mocap.markerset import Markers


@pytest.fixture
def take(tmp_path):
    pos = np.zeros((10, 2, 3))
    pos[:, :, 2] = 1.0
    pos[2:5, 0] = np.nan  # one gap of 3 frames
    pos[7, 0] = np.nan  # and one of 1
    pos[9, 1] = np.nan
    m = Markers(("LASI", "RASI"), pos, 100.0, residuals=np.full((10, 2), 0.001))
    return write_markers(tmp_path / "take.trc", m), m


def test_info_marker_file_text_and_json(take, capsys):
    path, m = take
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "markers   2" in out and "10 at 100 Hz" in out and "mm as stored, Y-up" in out
    assert main(["info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "trc" and info["markers"] == 2 and info["frames"] == 10
    assert info["rate_hz"] == 100.0 and info["units"] == "mm" and info["duration_s"] == pytest.approx(0.1)
    assert info["gaps"][0] == {"name": "LASI", "missing_frames": 4, "gaps": 2, "longest_gap": 3}
    assert info["gaps"][1] == {"name": "RASI", "missing_frames": 1, "gaps": 1, "longest_gap": 1}
    assert info["extent_m"]["max"][2] == pytest.approx(1.0)  # Z-up inside


def test_convert_trc_c3d_trc(take, tmp_path, capsys):
    path, m = take
    c3d = tmp_path / "take.c3d"
    assert main(["convert", str(path), str(c3d), "--units", "m"]) == 0
    assert main(["info", "--json", str(c3d)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "c3d" and info["units"] == "m" and info["stored"]["storage"] == "float"
    back = read_markers(c3d)
    np.testing.assert_allclose(back.positions, m.positions, rtol=1e-7)
    assert main(["convert", str(c3d), str(path)]) == 1  # exists
    again = tmp_path / "again.trc"
    assert main(["convert", str(c3d), str(again), "--up", "z"]) == 0
    assert read_markers_info(again, up="z")[1]["units"] == "m"  # the input's units by default
    np.testing.assert_allclose(read_markers(again, up="z").positions, m.positions, atol=1e-8)


@pytest.mark.parametrize("argv,code,needle", [
    (["convert", "{trc}", "{tmp}/o.bvh"], 2, "marker files convert to marker files"),
    (["convert", "{trc}", "{tmp}/o.c3d", "--scale", "2"], 2, "--order and --scale"),
    (["convert", "{trc}", "{tmp}/o.trc", "--units", "in"], 2, "TRC files store"),
    (["convert", "{trc}", "{tmp}/o.xyz"], 2, "not take.trc to o.xyz"),
    (["info", "{tmp}/bad.c3d"], 1, "bad.c3d: not a C3D file"),
])
def test_marker_errors(take, tmp_path, capsys, argv, code, needle):
    path, _ = take
    (tmp_path / "bad.c3d").write_bytes(b"junk" * 200)
    argv = [a.format(trc=path, tmp=tmp_path) for a in argv]
    assert main(argv) == code
    assert needle in capsys.readouterr().err


# ------------------------------------------------------------------------------- mocap edit filter on markers


@pytest.fixture
def noisy(tmp_path):
    rng = np.random.default_rng(5)
    f = 400
    t = np.arange(f) / 200.0
    pos = np.stack([np.sin(2 * np.pi * 1.5 * t + k) for k in range(9)], -1).reshape(f, 3, 3) * 0.2
    pos[..., 2] += 1.0
    noisy = pos + rng.normal(0, 0.002, pos.shape)
    noisy[50:70, 0] = np.nan  # a gap
    noisy[300, 1] = np.nan  # a one-frame gap
    m = Markers(("A", "B", "C"), noisy, 200.0, residuals=np.full((f, 3), 0.0004))
    return write_markers(tmp_path / "noisy.c3d", m), m, pos


@pytest.mark.parametrize("method,opts", [
    ("butterworth", ["--cutoff", "6"]),
    ("savgol", ["--window", "21", "--polyorder", "2"]),
    ("gaussian", ["--sigma", "0.02s"]),
    ("median", ["--window", "5"]),
])
@pytest.mark.parametrize("out_ext", [".c3d", ".trc"])
def test_edit_filter_marker_files(noisy, tmp_path, method, opts, out_ext):
    from mocap.edit.markers import filter_markers

    path, m, clean = noisy
    out = tmp_path / f"out{out_ext}"
    assert main(["edit", "filter", str(path), "-o", str(out), "--method", method, *opts]) == 0
    back = read_markers(out)
    src = read_markers(path)
    assert back.names == m.names and back.rate == 200.0 and back.n_frames == m.n_frames
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(m.positions))  # gaps preserved
    params = {"butterworth": dict(cutoff=6.0), "savgol": dict(window=21, polyorder=2),
              "gaussian": dict(sigma=4.0), "median": dict(window=5)}[method]
    want = filter_markers(src.positions, 200.0, method, **params)
    atol = 0.5e-8 * (1 + 1e-6) + 1e-12 if out_ext == ".trc" else 2e-7  # the output file's precision
    np.testing.assert_allclose(back.positions, want, rtol=0, atol=atol)
    if method != "median":  # it does smooth: much less frame-to-frame roughness (second differences)
        rough = [np.nanstd(np.diff(x.positions, 2, axis=0)) for x in (back, src)]
        assert rough[0] < 0.5 * rough[1]
    if out_ext == ".c3d":
        np.testing.assert_allclose(back.residuals, src.residuals)  # residuals carried through


@pytest.mark.parametrize("argv,code,needle", [
    (["edit", "filter", "{c3d}", "-o", "{tmp}/o.c3d"], 2, "--cutoff is required"),
    (["edit", "filter", "{c3d}", "-o", "{tmp}/o.c3d", "--cutoff", "150"], 2, "--cutoff"),
    (["edit", "filter", "{c3d}", "-o", "{tmp}/o.c3d", "--cutoff", "6", "--joints", "A"], 2,
     "--joints applies"),
    (["edit", "filter", "{c3d}", "-o", "{tmp}/o.bvh", "--cutoff", "6"], 2, "written as marker files"),
    (["edit", "reverse", "{c3d}", "-o", "{tmp}/o.c3d"], 2, "works on BVH motions"),
    (["edit", "filter", "{c3d}", "-o", "{c3d}", "--cutoff", "6", "--force"], 2, "same file"),
    (["edit", "filter", "{c3d}", "-o", "{tmp}/o.trc", "--cutoff", "6", "--units", "in"], 2,
     "TRC files store"),
])
def test_edit_filter_marker_errors(noisy, tmp_path, capsys, argv, code, needle):
    path, _, _ = noisy
    argv = [a.format(c3d=path, tmp=tmp_path) for a in argv]
    assert main(argv) == code
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1

"""The reconstruct stage's entry points on synthetic sessions: labelled and unlabelled detections against the
truth markers, the report, and bad input (unknown camera, missing frame rate)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mocap.detections import Detections
from mocap.errors import FormatError, MocapError
from mocap.io.calibration_toml import read_calibration
from mocap.io.detections import read_detections
from mocap.io.trc import read_trc
from mocap.reconstruct import ReconstructOptions, reconstruct, reconstruct_session
from mocap.synth.session import SynthOptions, make_session

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data" / "session"


@pytest.fixture(scope="module")
def unlabelled(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "walk"
    make_session(root, SynthOptions(duration=1.0, calibration=False, seed=1))
    return root


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "walk_labelled"
    make_session(root, SynthOptions(duration=0.5, calibration=False, labelled=True, seed=2))
    return root


def truth_error(markers, session):
    """(RMS error m, share of the true samples reconstructed, share of samples > 1 cm off) by name."""
    tr = read_trc(session / "truth" / "markers.trc")
    idx = [tr.names.index(n) for n in markers.names]
    d = np.linalg.norm(markers.positions - tr.positions[:, idx], axis=2)
    ok = np.isfinite(d)
    return float(np.sqrt(np.mean(d[ok] ** 2))), ok.mean(), float((d[ok] > 0.01).mean())


def test_labelled_session(labelled):
    res = reconstruct_session(labelled, calibration=labelled / "truth" / "calibration.toml")
    from mocap.io.markerset_toml import read_markerset

    ms = read_markerset(labelled / "truth" / "markerset.toml")
    assert res.markers.names == ms.names  # the marker set's order
    rms, cover, wrong = truth_error(res.markers, labelled)
    assert rms < 1e-3 and cover > 0.97 and wrong == 0
    r = res.markers.residuals
    seen = res.markers.visible() & ~(res.markers.filled if res.markers.filled is not None else False)
    assert np.isfinite(r[seen]).all() and np.nanmax(r) < 0.005  # metres
    rep = res.report
    json.dumps(rep)
    assert rep["input"]["labelled"] and rep["points"]["total"] == len(res.points)
    rig, _ = read_calibration(labelled / "truth" / "calibration.toml")
    assert set(rep["residuals_per_camera"]) == set(rig.names)
    for k in ("markers", "gaps_filled", "ghosts_rejected", "timings_s"):
        assert k in rep
    assert "tracking" not in res.timings  # labelled input skips tracking and labelling


def test_sample_session_is_read_only():
    if not SAMPLE.is_dir():
        pytest.skip("sample_data/session is absent")
    before = sorted(p.relative_to(SAMPLE) for p in SAMPLE.rglob("*"))
    res = reconstruct_session(SAMPLE, calibration=SAMPLE / "truth" / "calibration.toml")
    rms, cover, wrong = truth_error(res.markers, SAMPLE)
    assert rms < 3e-3 and cover > 0.9 and wrong == 0  # 1024 x 544 px: ~1.7 mm, the noise's level
    assert sorted(p.relative_to(SAMPLE) for p in SAMPLE.rglob("*")) == before


def test_unlabelled_without_template(unlabelled):
    rig, _ = read_calibration(unlabelled / "truth" / "calibration.toml")
    det = read_detections(unlabelled / "capture" / "detections.csv", camera_names=rig.names)
    res = reconstruct(det, rig, 120.0)
    m = res.markers
    assert m.names[0] == "M001" and m.rate == 120.0 and m.n_frames == det.n_frames
    tr = read_trc(unlabelled / "truth" / "markers.trc")
    pos = m.positions.reshape(m.n_frames, -1, 3)
    d = np.linalg.norm(pos[:, :, None] - tr.positions[:, None], axis=3)  # (F, T, M)
    best = np.where(np.isnan(d), np.inf, d).min(axis=2)
    ok = np.isfinite(pos).all(-1)
    filled = m.filled if m.filled is not None else np.zeros(ok.shape, bool)
    assert (best[ok & ~filled] < 0.005).mean() > 0.999  # ghosts well under 0.1 %
    # nearly every true marker-frame has a point (a few are seen by fewer than 3 cameras)
    assert res.report["points"]["total"] >= 0.98 * np.isfinite(tr.positions).all(-1).sum()
    assert res.report["ghosts_rejected"]["detections_unused"] >= 0
    assert np.isfinite(res.points.xyz).all()


def test_unlabelled_session_with_template(unlabelled):
    res = reconstruct_session(unlabelled, calibration=unlabelled / "truth" / "calibration.toml",
                              options=ReconstructOptions(max_spline_gap=5))
    from mocap.io.markerset_toml import read_markerset

    assert set(res.markers.names) <= set(read_markerset(unlabelled / "truth" / "markerset.toml").names) | {
        n for n in res.markers.names if n.startswith("M")}
    assert "labelling" in res.report and "labelling" in res.timings
    assert res.report["options"]["max_spline_gap"] == 5


def test_camera_not_in_calibration(unlabelled):
    rig, _ = read_calibration(unlabelled / "truth" / "calibration.toml")
    det = read_detections(unlabelled / "capture" / "detections.csv")
    names = list(det.camera_names)
    names[2] = "cam99"
    bad = Detections(det.frame, det.camera, det.xy, tuple(names))
    with pytest.raises(MocapError, match="cam99"):
        reconstruct(bad, rig, 120.0)
    # in another order, the cameras are matched by name
    perm = Detections(det.frame, det.camera, det.xy, det.camera_names)
    assert len(reconstruct(perm.select(perm.frame < 10), rig, 120.0).points) > 0


def test_csv_naming_an_unknown_camera(unlabelled, tmp_path):
    rig, _ = read_calibration(unlabelled / "truth" / "calibration.toml")
    text = (unlabelled / "capture" / "detections.csv").read_text().splitlines()
    text[5] = text[5].replace(text[5].split(",")[1], "cam42")
    (tmp_path / "d.csv").write_text("\n".join(text) + "\n")
    with pytest.raises(FormatError, match=r"d.csv:6: camera: unknown name 'cam42'"):
        read_detections(tmp_path / "d.csv", camera_names=rig.names)


@pytest.mark.parametrize("row, message", [("", None), ("3,cam01,,", "x: expected a number, found ''"),
                                          (",,,", "frame: expected a whole number, found ''"),
                                          ("3,cam01,12.5,abc", "y: expected a number, found 'abc'"),
                                          ("3,cam01,1e400,2", "x: expected a finite number")])
def test_empty_or_non_numeric_rows(tmp_path, row, message):
    p = tmp_path / "d.csv"
    p.write_text(f"frame,camera,x,y\n0,cam01,1.5,2.5\n{row}\n   \n1,cam01,3,4\n")
    if message is None:  # blank lines (and lines of spaces) are skipped
        assert len(read_detections(p)) == 2
        return
    with pytest.raises(FormatError) as e:
        read_detections(p)
    assert e.value.line == 3 and message in str(e.value)


def test_frame_rate_missing(unlabelled, tmp_path):
    rig, _ = read_calibration(unlabelled / "truth" / "calibration.toml")
    det = read_detections(unlabelled / "capture" / "detections.csv", camera_names=rig.names)
    for rate in (None, 0.0, float("nan"), "fast"):
        with pytest.raises(MocapError, match="frame rate"):
            reconstruct(det, rig, rate)
    s = tmp_path / "s"
    shutil.copytree(unlabelled, s)
    toml = (s / "session.toml").read_text()
    (s / "session.toml").write_text("\n".join(ln for ln in toml.splitlines() if not ln.startswith("fps")))
    with pytest.raises(MocapError, match=r"\[session\] fps: frame rate missing"):
        reconstruct_session(s, calibration=s / "truth" / "calibration.toml")


def test_session_errors(unlabelled, tmp_path):
    with pytest.raises(MocapError, match="no session.toml"):
        reconstruct_session(tmp_path)
    with pytest.raises(MocapError, match="calibration not found"):
        reconstruct_session(unlabelled)  # no output/calibration.toml yet
    s = tmp_path / "s"
    shutil.copytree(unlabelled, s)
    with open(s / "session.toml", "a") as f:
        f.write("\n[reconstruct]\nmin_camera = 3\n")
    with pytest.raises(FormatError, match=r"\[reconstruct\] min_camera: unknown setting"):
        reconstruct_session(s, calibration=s / "truth" / "calibration.toml")


def test_session_options_are_checked(unlabelled, tmp_path):
    s = tmp_path / "s"
    shutil.copytree(unlabelled, s)
    base = (s / "session.toml").read_text()
    for line, message in (("min_cameras = \"three\"", "min_cameras: expected int"),
                          ("min_cameras = 1", "min_cameras must be between 2"),
                          ("outlier_px = true", "outlier_px: expected float")):
        (s / "session.toml").write_text(base + f"\n[reconstruct]\n{line}\n")
        with pytest.raises(MocapError, match=message):
            reconstruct_session(s, calibration=s / "truth" / "calibration.toml")
    (s / "session.toml").write_text(base + "\n[reconstruct]\nmin_cameras = 4\noutlier_px = 2\n"
                                    "two_camera_gate = 0\n")
    res = reconstruct_session(s, calibration=s / "truth" / "calibration.toml")
    assert res.report["options"]["min_cameras"] == 4 and res.report["options"]["outlier_px"] == 2
    assert res.report["points"]["cameras_per_point"]["min"] >= 4

"""The calibration stage on synthetic detections (no images): exact recovery without noise, the noise
floor with it, the world frame, checkerboard symmetry, the wand alone, and the bad-input errors."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.calibrate.boards import parse_board
from mocap.calibrate.detect import CameraViews, View
from mocap.calibrate.extrinsics import rotation_angle
from mocap.calibrate.pipeline import CalibrateOptions, calibrate, calibrate_views
from mocap.calibrate.synthetic import synthetic_views
from mocap.errors import MocapError, UsageError
from mocap.synth.calibration_data import board_wave_poses, floor_pose, floor_poses
from mocap.synth.rig import make_rig

CHARUCO = parse_board("charuco:7x5:0.16:0.12:DICT_4X4_50")
VMIN, VMAX = np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 1.8])


def _errors(rig, truth):
    return {"fx": float(np.abs(rig.K[:, 0, 0] / truth.K[:, 0, 0] - 1).max()),
            "pp": float(np.linalg.norm(rig.K[:, :2, 2] - truth.K[:, :2, 2], axis=1).max()),
            "centre": float(np.linalg.norm(rig.centers - truth.centers, axis=1).max()),
            "angle": float(np.degrees(rotation_angle(rig.R, truth.R)).max())}


@pytest.fixture(scope="module")
def scene():
    rig = make_rig(VMIN, VMAX, n_cameras=4, resolution=(1280, 720), seed=3)
    poses = board_wave_poses(VMIN, VMAX, n_poses=40, seed=3, spec=CHARUCO)
    return rig, poses


def test_exact_recovery_without_noise(scene):
    rig, poses = scene
    det = synthetic_views(CHARUCO, rig, poses, noise_px=0.0)
    floor = synthetic_views(CHARUCO, rig, [floor_pose(CHARUCO)], noise_px=0.0, names=["floor"],
                            min_visible=0.1)
    # the whole model, k3 too (by default k3 is held where the corners stay near the image centre, as here)
    r = calibrate_views(det, CHARUCO, floor=floor, options=CalibrateOptions(k3_reach=0.0))
    assert r.report["k3_held"] == []
    e = _errors(r.rig, rig)
    assert e["fx"] < 1e-6 and e["pp"] < 1e-3 and e["centre"] < 1e-5 and e["angle"] < 1e-5, e
    np.testing.assert_allclose(r.rig.dist, rig.dist, atol=1e-5)
    assert r.report["error_px"] < 1e-5
    assert r.report["floor"] and "floor board" in r.metadata["world"]
    # the report is JSON-serialisable and complete per camera
    import json

    json.dumps(r.report)
    assert [c["name"] for c in r.report["cameras"]] == list(rig.names)
    for c in r.report["cameras"]:
        assert c["views_detected"] >= c["views_used"] >= 4 and c["rms_px"] < 1e-5


def test_noise_floor_and_accuracy(scene):
    rig, poses = scene
    noise = 0.1
    det = synthetic_views(CHARUCO, rig, poses, noise_px=noise, seed=1)
    floor = synthetic_views(CHARUCO, rig, [floor_pose(CHARUCO)], noise_px=noise, seed=2, names=["floor"],
                            min_visible=0.1)
    r = calibrate_views(det, CHARUCO, floor=floor)
    # 2D RMS of N(0, noise) per axis is sqrt(2) noise, less the parameters' share of the degrees of freedom
    assert r.report["error_px"] < 1.2 * np.sqrt(2) * noise
    assert r.report["error_px"] > 0.8 * np.sqrt(2) * noise
    # the floor fitted afterwards with the cameras held: the board views alone are at the noise floor; here,
    # where a board-only wave leaves the cameras loose, the floor fits them less well
    held = calibrate_views(det, CHARUCO, floor=floor, options=CalibrateOptions(floor_in_adjustment=False))
    assert 0.8 * np.sqrt(2) * noise < held.report["board_rms_px"] < 1.2 * np.sqrt(2) * noise
    assert held.report["floor_rms_px"] > 1.5 * held.report["board_rms_px"]
    # the noise levels the adjustment weighted by (from the first pass, intrinsics still from
    # calibrateCamera): about the injected noise per axis
    levels = [c["noise_px"]["board"] for c in r.report["cameras"]]
    assert 0.7 * noise < min(levels) and max(levels) < 1.3 * noise, levels
    e = _errors(r.rig, rig)
    # a board-only wave of 40 poses leaves the principal point and tangential distortion correlated (see
    # docs/calibration.md): these bounds are loose; exactness is tested without noise above
    assert e["fx"] < 5e-3 and e["centre"] < 0.03 and e["angle"] < 1.0, e


def _lens_error_px(rig, truth, c, reach):
    """Largest difference (px) between the estimated and the true lens model (distortion times focal
    length, the principal point's offset left out) over normalised radii from ``reach`` x the image corner's
    to the corner itself, on rays in 16 directions."""
    from mocap.camera_model import distort

    w, h = truth.sizes[c]
    K = truth.K[c]
    r_c = np.hypot(max(K[0, 2], w - 1 - K[0, 2]) / K[0, 0], max(K[1, 2], h - 1 - K[1, 2]) / K[1, 1])
    a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    r = np.linspace(reach, 1.0, 8)[:, None] * r_c
    xn = np.stack([r * np.cos(a), r * np.sin(a)], axis=-1).reshape(-1, 2)
    d = (distort(rig.dist[c], xn) - distort(truth.dist[c], xn)) * np.array([K[0, 0], K[1, 1]])
    return float(np.linalg.norm(d, axis=1).max())


def test_k3_held_where_the_points_do_not_reach_out(scene):
    """Board corners and wand blobs within a third of the image radius cannot tell k3 from k1 and k2:
    fitted anyway (0.1 px board, 0.2 px wand noise), k3 runs off to tens (true: 0.003-0.007) and the lens
    model is wrong by ~1000 px and more at the image corners. By default such a camera's k3 is held (at 0,
    its start) and named in the report: 10x closer there, and the same fit inside the points' reach."""
    from mocap.synth.calibration_data import wand_detections, wand_wave

    rig, poses = scene
    det = synthetic_views(CHARUCO, rig, poses, noise_px=0.1, seed=1)
    floor = synthetic_views(CHARUCO, rig, [floor_pose(CHARUCO)], noise_px=0.1, seed=2, names=["floor"],
                            min_visible=0.1)
    sp = (0.0, 0.2, 0.5)
    wd = wand_detections(rig, wand_wave(VMIN, VMAX, duration_s=6.0, fps=60, spacing=sp, seed=3), noise_px=0.2,
                         seed=3)
    kw = {"floor": floor, "wand": (wd.frame, wd.camera, wd.xy), "wand_spacing": sp}
    r = calibrate_views(det, CHARUCO, **kw)
    reach = np.array([c["reach"] for c in r.report["cameras"]])
    assert np.all((reach > 0.2) & (reach < 0.4)), reach  # the points' radius over the image corner's
    assert r.report["k3_held"] == list(rig.names) and np.all(r.rig.dist[:, 4] == 0.0)
    free = calibrate_views(det, CHARUCO, **kw, options=CalibrateOptions(k3_reach=0.0))
    assert free.report["k3_held"] == [] and np.abs(free.rig.dist[:, 4]).max() > 1.0
    held_err = np.array([_lens_error_px(r.rig, rig, c, 0.5) for c in range(4)])
    free_err = np.array([_lens_error_px(free.rig, rig, c, 0.5) for c in range(4)])
    assert np.all(held_err < free_err / 3) and held_err.max() < free_err.max() / 10, (held_err, free_err)
    # inside the points' reach both fit the same: holding k3 costs nothing there
    assert abs(r.report["error_px"] - free.report["error_px"]) < 0.002
    # the threshold is per camera
    q = float(np.median(reach))
    some = calibrate_views(det, CHARUCO, **kw, options=CalibrateOptions(k3_reach=q))
    assert some.report["k3_held"] == [n for n, x in zip(rig.names, reach, strict=True) if x < q]
    with pytest.raises(UsageError):
        CalibrateOptions(k3_reach=1.5).validate()


def _floor_frame_bound_deg(rig, noise_px):
    """Cramer-Rao bound (deg, RMS of the 3D rotation error) of the floor board's orientation from its
    corners alone, every camera's pose and lens known exactly: the best any world frame from it can do."""
    from mocap.calibrate.bundle import BoardObs, board_residuals, cam_vector

    floor = synthetic_views(CHARUCO, rig, [floor_pose(CHARUCO)], noise_px=0.0, names=["floor"],
                            min_visible=0.1)
    P = CHARUCO.object_points()
    cam = np.concatenate([np.full(len(v.ids), c) for c, n in enumerate(rig.names) for v in floor[n].views])
    obj = np.concatenate([P[v.ids] for n in rig.names for v in floor[n].views])
    obs = BoardObs(cam, np.zeros(len(cam), np.int64), obj, np.zeros((len(cam), 2)))
    _, _, Jp = board_residuals(cam_vector(rig.K, rig.dist, rig.rvec, rig.tvec),
                               np.concatenate(floor_pose(CHARUCO))[None], obs, jac=True)
    cov = noise_px ** 2 * np.linalg.inv(np.einsum("nri,nrj->ij", Jp, Jp))
    return float(np.degrees(np.sqrt(np.trace(cov[:3, :3]))))


def test_floor_frame_at_the_floor_boards_noise_bound(scene, tmp_path):
    """The world frame comes from the floor board adjusted jointly with every camera: with the lenses known,
    its orientation error is at the bound of the floor corners' own noise (a 1.1 m board seen at grazing
    angles from 3-5 m: 0.035 deg with 0.1 px here; a 0.01 deg tilt moves a camera 5 m away by 0.9 mm), and
    what is left after the best rigid alignment is the rig's own error."""
    from mocap.io.calibration_toml import write_calibration

    rig, poses = scene
    write_calibration(tmp_path / "truth.toml", rig)
    bound = _floor_frame_bound_deg(rig, 0.1)
    assert 0.02 < bound < 0.05, bound
    errs = []
    for seed in range(4):
        det = synthetic_views(CHARUCO, rig, poses, noise_px=0.1, seed=seed)
        floor = synthetic_views(CHARUCO, rig, [floor_pose(CHARUCO)], noise_px=0.1, seed=seed + 10,
                                names=["floor"], min_visible=0.1)
        r = calibrate_views(det, CHARUCO, floor=floor, intrinsics=tmp_path / "truth.toml",
                            options=CalibrateOptions(refine_intrinsics=False))
        # the rotation of the rigid transform that best aligns the estimated camera centres with the true ones
        a, b = r.rig.centers - r.rig.centers.mean(0), rig.centers - rig.centers.mean(0)
        U, _, Vt = np.linalg.svd(b.T @ a)
        A = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
        errs.append(np.degrees(np.arccos(np.clip((np.trace(A) - 1) / 2, -1, 1))))
        aligned = (r.rig.centers - r.rig.centers.mean(0)) @ A.T + rig.centers.mean(0)
        assert np.linalg.norm(aligned - rig.centers, axis=1).max() < 0.002  # the rig itself: 0.8-1.4 mm
    errs = np.array(errs)
    assert errs.max() < 2.5 * bound and np.sqrt(np.mean(errs ** 2)) < 1.5 * bound, (errs, bound)


def test_world_frame_from_several_floor_placements(scene, tmp_path):
    """A floor board of its own spec laid at several places: exact without noise; fitted with the cameras
    held (``floor_in_adjustment = false``) the cameras are those of the calibration without a floor; with
    noise on the floor corners, the plane through all placements tilts less than one board, and frames of
    the board lying still at the origin average its origin and X."""
    from dataclasses import replace

    from mocap.io.calibration_toml import write_calibration

    rig, poses = scene
    big = parse_board("charuco:10x7:0.24:0.18:DICT_4X4_50")
    fposes, fnames = floor_poses(big, VMIN, VMAX, 4, seed=1)
    det = synthetic_views(CHARUCO, rig, poses, noise_px=0.0)
    floor = synthetic_views(big, rig, fposes, noise_px=0.0, names=fnames, min_visible=0.1)
    opt = CalibrateOptions(floor_board=big.spec, k3_reach=0.0)
    r = calibrate_views(det, CHARUCO, floor=floor, options=opt)
    e = _errors(r.rig, rig)
    assert e["centre"] < 1e-5 and e["angle"] < 1e-5, e
    fb = r.report["floor_board"]
    assert fb["board"] == big.spec and fb["placements"] == 4 and fb["reference_frames"] == 1
    assert fb["plane_rms_mm"] < 1e-3 and min(fb["spread_m"]) > 1.5 and set(fb["images"]) == set(fnames)
    assert "4 images" in r.report["world_frame"] and "'floor'" in r.report["world_frame"]
    held = calibrate_views(det, CHARUCO, floor=floor, options=replace(opt, floor_in_adjustment=False))
    assert _errors(held.rig, rig)["centre"] < 1e-5
    free = calibrate_views(det, CHARUCO, options=CalibrateOptions(k3_reach=0.0))
    np.testing.assert_array_equal(held.rig.K, free.rig.K)
    R_rel = held.rig.R[1:] @ held.rig.R[0].T  # camera 0 -> camera k, whatever the world frame
    np.testing.assert_allclose(R_rel, free.rig.R[1:] @ free.rig.R[0].T, atol=1e-12)
    with pytest.raises(UsageError, match="floor-board"):
        CalibrateOptions(floor_board="charuco:7x5").validate()

    # noise on the floor corners only (the cameras known): the world frame's tilt and heading
    write_calibration(tmp_path / "truth.toml", rig)
    known = CalibrateOptions(floor_board=big.spec, refine_intrinsics=False, floor_in_adjustment=False)
    frames = [fposes[0]] * 4
    fstems = ["floor", "floor_f1", "floor_f2", "floor_f3"]

    def frame_errors(placements, stems, seed):
        fl = synthetic_views(big, rig, placements, noise_px=0.3, seed=seed, names=stems, min_visible=0.1)
        out = calibrate_views(det, CHARUCO, floor=fl, intrinsics=tmp_path / "truth.toml", options=known)
        z_est, z_true = out.rig.R[0][:, 2], rig.R[0][:, 2]  # world Z in camera 0's frame
        x_est, x_true = out.rig.R[0][:, 0], rig.R[0][:, 0]
        return (np.degrees(np.arccos(np.clip(z_est @ z_true, -1, 1))),
                np.degrees(np.arccos(np.clip(x_est @ x_true, -1, 1))))

    one, spread, still = (np.array([frame_errors(p, n, seed) for seed in range(3)])
                          for p, n in ((fposes[:1], fnames[:1]), (fposes, fnames), (frames, fstems)))
    assert spread[:, 0].mean() < 0.5 * one[:, 0].mean(), (spread, one)  # tilt: the plane over metres
    assert still[:, 1].mean() < 0.8 * one[:, 1].mean(), (still, one)  # heading: 4 frames averaged


def test_checkerboard_reversed_corner_order(scene):
    rig, _ = scene
    spec = parse_board("checkerboard:7x5:0.1")
    poses = board_wave_poses(VMIN, VMAX, n_poses=40, seed=4, spec=spec)
    det = synthetic_views(spec, rig, poses, noise_px=0.0, min_visible=1.0)  # checkerboards: all corners
    # findChessboardCorners may start at either end: reverse the ids in every other view of every camera
    n = spec.n_corners
    flipped = {}
    for cam, cv in det.items():
        views = [View(v.name, np.arange(n), v.xy[::-1] if k % 2 else v.xy) for k, v in enumerate(cv.views)]
        flipped[cam] = CameraViews(cam, cv.size, views, cv.images, cv.skipped)
    r = calibrate_views(flipped, spec)
    centred = [r.rig.centers - r.rig.centers.mean(0), rig.centers - rig.centers.mean(0)]
    # no floor: compare the rig's shape (distances between camera centres)
    d_est = np.linalg.norm(centred[0][:, None] - centred[0][None], axis=2)
    d_true = np.linalg.norm(centred[1][:, None] - centred[1][None], axis=2)
    np.testing.assert_allclose(d_est, d_true, atol=1e-5)
    assert r.report["error_px"] < 1e-5
    assert "no floor board" in r.report["world_frame"]


@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_wand_alone_with_nominal_intrinsics(tmp_path, noise, capsys):
    from mocap.cameras import CameraRig
    from mocap.io.calibration_toml import write_calibration
    from mocap.io.wand_csv import write_wand_csv
    from mocap.synth.calibration_data import wand_detections, wand_wave

    vmin, vmax = np.array([-1.5, -1.5, 0.0]), np.array([1.5, 1.5, 1.8])
    rig = make_rig(vmin, vmax, n_cameras=4, resolution=(1280, 720), seed=5)
    spacing = (0.0, 0.2, 0.5)
    wand = wand_detections(rig, wand_wave(vmin, vmax, duration_s=6, fps=60, spacing=spacing, seed=5),
                           noise_px=noise, seed=5)
    write_wand_csv(tmp_path / "wand.csv", wand, rig.names, marker=False)  # real systems give no labels
    K = rig.K.copy()
    K[:, 0, 0] *= 1.03
    K[:, 1, 1] *= 1.03
    nominal = CameraRig(rig.names, rig.sizes, K, rig.dist, np.zeros((4, 3)), np.zeros((4, 3)))
    write_calibration(tmp_path / "nominal.toml", nominal)
    if noise == 0:
        r = calibrate(None, None, wand=tmp_path / "wand.csv", wand_spacing=spacing,
                      intrinsics=tmp_path / "nominal.toml")
    else:  # through the command line
        import json

        from cli.main import main

        out = tmp_path / "cal.toml"
        assert main(["calibrate", "--wand", str(tmp_path / "wand.csv"), "--wand-spacing", "0,0.2,0.5",
                     "--intrinsics", str(tmp_path / "nominal.toml"), "-o", str(out), "--json"]) == 0
        from types import SimpleNamespace

        from mocap.io.calibration_toml import read_calibration

        r = SimpleNamespace(rig=read_calibration(out)[0], report=json.loads(capsys.readouterr().out))
    assert r.report["initialised_from"] == "wand" and r.report["wand_frames"] > 200
    assert r.report["wand_rms_px"] < 1.2 * np.sqrt(2) * noise + 1e-4  # the CSV has 4 decimals
    # scale from the wand: the distances between camera centres (7-12 m here)
    d_est = np.linalg.norm(r.rig.centers[:, None] - r.rig.centers[None], axis=2)
    d_true = np.linalg.norm(rig.centers[:, None] - rig.centers[None], axis=2)
    fx = np.abs(r.rig.K[:, 0, 0] / rig.K[:, 0, 0] - 1).max()  # from 3 % off
    if noise == 0:
        assert np.abs(d_est - d_true).max() < 2e-4 and fx < 2e-5
    else:  # 360 frames, 0.1 px
        assert np.abs(d_est - d_true).max() < 0.02 and fx < 3e-3


def test_intrinsics_only_and_too_few_views(scene):
    rig, poses = scene
    det = synthetic_views(CHARUCO, rig, poses, noise_px=0.05)
    r = calibrate_views(det, CHARUCO, intrinsics_only=True)
    assert r.metadata["intrinsics_only"] is True and "identity" in r.metadata["note"]
    np.testing.assert_array_equal(r.rig.rvec, 0.0)
    assert np.abs(r.rig.K[:, 0, 0] / rig.K[:, 0, 0] - 1).max() < 0.02
    cam = rig.names[1]
    det[cam].views = det[cam].views[:2]
    with pytest.raises(MocapError, match=rf"camera {cam}: only 2 usable board views"):
        calibrate_views(det, CHARUCO)


def test_disconnected_cameras_named(scene):
    rig, poses = scene
    det = synthetic_views(CHARUCO, rig, poses, noise_px=0.0)
    # give the last two cameras their own view names: they then share no view with the first two
    for cam in rig.names[2:]:
        det[cam].views = [View("x" + v.name, v.ids, v.xy) for v in det[cam].views]
    with pytest.raises(MocapError, match="share no board views") as e:
        calibrate_views(det, CHARUCO)
    msg = str(e.value)
    assert f"{rig.names[0]}, {rig.names[1]}" in msg and f"{rig.names[2]}, {rig.names[3]}" in msg


def test_no_board_anywhere_and_unreadable(tmp_path):
    import cv2

    for cam in ("camA", "camB"):
        (tmp_path / cam).mkdir()
        cv2.imwrite(str(tmp_path / cam / "0000.png"), np.full((120, 160), 128, np.uint8))
    (tmp_path / "camA" / "0001.png").write_bytes(b"not a png")
    with pytest.raises(MocapError, match=r"board charuco:7x5:0\.16:0\.12:DICT_4X4_50 not found in any of 3 "
                                         r"images.*:legacy"):
        calibrate(tmp_path, CHARUCO.spec, options=CalibrateOptions(workers=1))
    from mocap.calibrate.detect import detect_all

    det = detect_all(tmp_path, CHARUCO, workers=1)
    assert det["camA"].skipped == {"no_board": ["0000"], "unreadable": ["0001"]}
    assert det["camA"].images == 2


def test_bad_spec_is_usage_error():
    from mocap.errors import UsageError

    with pytest.raises(UsageError, match="board spec"):
        calibrate("/nonexistent", "charuco:7x5:0.16")
    with pytest.raises(UsageError, match="distortion"):
        calibrate("/nonexistent", CHARUCO.spec, options=CalibrateOptions(distortion="k9"))


def _png_declaring(width: int, height: int) -> bytes:
    """A PNG header declaring width x height grey pixels (and a few bytes of data)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * 16)) + chunk(b"IEND", b""))


def test_huge_declared_png_is_unreadable_not_a_crash(tmp_path):
    """cv2.imread raises cv2.error (not None) on a header of 100000 x 100000 pixels."""
    import cv2

    from mocap.calibrate.detect import detect_all

    (tmp_path / "camA").mkdir()
    cv2.imwrite(str(tmp_path / "camA" / "0000.png"), np.full((120, 160), 128, np.uint8))
    (tmp_path / "camA" / "0001.png").write_bytes(_png_declaring(100000, 100000))
    with pytest.raises(cv2.error):
        cv2.imread(str(tmp_path / "camA" / "0001.png"), cv2.IMREAD_GRAYSCALE)
    det = detect_all(tmp_path, CHARUCO, workers=1)
    assert det["camA"].skipped == {"no_board": ["0000"], "unreadable": ["0001"]}


def test_charuco_on_the_floor_at_a_grazing_angle():
    """A camera of the default rig sees the floor board at ~75 degrees from its normal: the default ArUco
    parameters find no marker (they are a few px tall); the floor's retry with `GRAZING_PARAMETERS` finds
    the whole board, at the true corners."""
    from mocap.calibrate.detect import _charuco_detector, detect_board
    from mocap.synth.board_render import render_board_view, visible_corners

    rig = make_rig([-1.5, -1.5, 0.0], [1.5, 1.5, 2.0], resolution=(2048, 1088))
    pose = floor_pose(CHARUCO)
    img = render_board_view(CHARUCO, rig, 2, pose, blur_sigma_px=0.7, noise_std=2.0,
                            rng=np.random.default_rng(2))
    uv, ok = visible_corners(CHARUCO, rig, 2, pose)
    assert ok.all()
    assert _charuco_detector(CHARUCO).detectBoard(img)[1] is None
    assert detect_board(img, CHARUCO)[2] == "no_board"  # the board images' setting: no retry
    ids, xy, status = detect_board(img, CHARUCO, grazing=True)
    assert status == "ok" and len(ids) == CHARUCO.n_corners
    e = np.linalg.norm(xy - uv[ids], axis=1)
    assert np.median(e) < 0.15  # px; a few of the farthest corners are off by ~1.5 px (squares ~4 px tall)


def test_triangulate_only_points_seen_twice():
    import warnings

    from mocap.calibrate.wand import triangulate

    rng = np.random.default_rng(3)
    R = [np.eye(3), _rot([0.0, 0.3, 0.0]), _rot([0.2, -0.3, 0.0])]
    Ps = np.stack([np.hstack([r, np.array([[0.5 * i], [0.0], [0.0]])]) for i, r in enumerate(R)])
    X = rng.uniform(-0.5, 0.5, (6, 3)) + [0, 0, 4.0]
    xh = np.einsum("cij,nj->nci", Ps, np.column_stack([X, np.ones(6)]))
    xn = xh[..., :2] / xh[..., 2:]
    valid = np.ones((6, 3), bool)
    valid[0] = [True, False, False]  # one view: NaN
    valid[1] = False  # none
    valid[2] = [False, True, True]
    xn[1] = np.nan  # unseen observations may hold NaN
    xn[2, 0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = triangulate(Ps, xn, valid)
        assert np.isnan(triangulate(Ps, xn[:2], valid[:2])).all()
    assert np.isnan(out[:2]).all()
    np.testing.assert_allclose(out[2:], X[2:], atol=1e-9)


def _rot(rvec):
    import cv2

    return cv2.Rodrigues(np.asarray(rvec, np.float64))[0]

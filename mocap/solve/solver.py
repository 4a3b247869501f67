"""`solve()`: labelled markers to a `Motion` on the skeleton (initial solution, IK fit, report).

Steps: match the take's markers to the marker set by name (others ignored with a warning); check the
units (observed marker-to-marker distances on a segment against the marker set's); optionally calibrate
the subject (`mocap.solve.subject_calibration.fit_subject`); the initial solution
(`mocap.solve.segment_frames.initial_motion_with_flags`, or the rest pose warm-started chunk by chunk
where that module is absent); the batched IK fit (`mocap.solve.ik`), optionally a second pass with a
temporal prior; joints whose whole subtree has no visible marker in a frame are filled from the
neighbouring frames (slerp) and flagged; the report.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from mocap.errors import MocapError
from mocap.markerset import Markers, MarkerSet
from mocap.motion import Motion, change_units, change_up
from mocap.skeleton import Skeleton

__all__ = ["SolveOptions", "SolveResult", "solve", "subject_limits", "joint_errors"]


@dataclass(frozen=True)
class SolveOptions:
    """Options of `solve` (lengths in metres, angles in radians; defaults meet issue 6's bars).

    robust_scale: Cauchy scale of the marker residuals (m; ``inf`` for plain least squares).
    rest_prior: weight (m/rad) pulling each non-root joint towards its rest rotation (splits an
    unobservable twist between joints; 3e-3 biases a well-observed joint by well under 0.01 degree).
    joint_limits: "auto" (the built-in subject's anatomical limits when the skeleton is the built-in
    subject's hierarchy), "none", or a `mocap.solve.ik.JointLimits`; limit_weight (m/rad) its penalty.
    smooth_window: frames of the temporal prior (after the per-frame IK, ``smooth_steps`` rounds of: smooth
    the current solution by a cubic Savitzky-Golay filter over that many frames, then one Gauss-Newton
    step of every frame with a prior towards it; 0 or 1: off, the per-frame pass only); smooth_weight
    (m/rad) and smooth_translation_weight its weights. On by default: with 1 mm marker noise the
    per-frame fit leaves joint angles 1-3 degrees noisy where the markers do not pin the split of a
    rotation between neighbouring joints (spine, clavicle and upper arm).
    smooth_steps: rounds of the temporal pass (1; a second round, smoothing the smoothed solution again,
    gains about 0.01 degree of swing on the synthetic walk, for a third more IK time).
    smooth_weight 0.03 with one step against 0.02 iterated to convergence (the earlier default): joint
    error 0.96 against 1.01 mm on the synthetic walk, 0.92 / 0.89 / 0.87 against 0.94 / 0.92 / 0.93 mm on
    the three real takes of ../shared/data/bvh (tests/test_solve_solver.py), marker RMS 1 % higher.
    max_iterations, chunk: see `mocap.solve.ik.IKOptions`.
    initial: "auto" (segment frames, else the rest pose), "segment-frames" or "rest".
    unit_check: raise when the take's marker distances and the marker set's differ by a factor of
    ``unit_check`` or more, or the take's markers spread outside 0.4 to 1.8 times as far as on the
    skeleton's rest pose (a file in mm read as cm, ...); 0 disables both checks.
    """

    robust_scale: float = 0.03
    rest_prior: float = 3e-3
    joint_limits: object = "auto"
    limit_weight: float = 0.1
    smooth_window: int = 15
    smooth_weight: float = 0.03
    smooth_translation_weight: float = 0.02
    smooth_steps: int = 1
    max_iterations: int = 60
    chunk: int = 32
    initial: str = "auto"
    unit_check: float = 1.6


@dataclass(frozen=True, eq=False)
class SolveResult:
    """motion on ``skeleton`` (the input skeleton's units and up axis, calibrated when fitted);
    markerset (calibrated when fitted); report (JSON-serialisable); timings (seconds)."""

    motion: Motion
    skeleton: Skeleton
    markerset: MarkerSet
    report: dict
    timings: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------------ helpers


def subject_limits(skeleton: Skeleton):
    """The built-in subject's anatomical joint limits (`mocap.synth.subject.JOINT_LIMITS`) as
    `JointLimits` for ``skeleton`` (any skeleton with the subject's joint names and parents), the root
    left free; None for any other skeleton."""
    from mocap.solve.ik import JointLimits
    from mocap.synth.subject import JOINT_LIMITS, subject_skeleton

    if not skeleton.same_hierarchy(subject_skeleton()):
        return None
    names = skeleton.names
    lo = np.radians([JOINT_LIMITS[n].lo for n in names])
    hi = np.radians([JOINT_LIMITS[n].hi for n in names])
    roots = skeleton.parents < 0
    lo[roots], hi[roots] = -np.inf, np.inf
    return JointLimits(tuple(JOINT_LIMITS[n].order for n in names),
                       np.array([JOINT_LIMITS[n].signs for n in names], float), lo, hi)


def _library_skeleton(sk: Skeleton) -> Skeleton:
    """The skeleton in metres, Z-up (the channels keep their layout)."""
    if sk.units == "m" and sk.up == "z":
        return sk
    from mocap.rotations import quat_identity

    m = Motion(sk, quat_identity((1, sk.n_joints)), np.asarray(sk.offsets)[sk.position_joints][None], 1.0)
    return change_up(change_units(m, "m"), "z").skeleton


def _match_markers(markers: Markers, markerset: MarkerSet):
    """(F, M, 3) observations in the marker set's order (NaN = missing: absent, NaN or inf), the names in
    the take but not in the set, and the set's names absent from the take."""
    index = {n: i for i, n in enumerate(markers.names)}
    obs = np.full((markers.n_frames, len(markerset), 3), np.nan)
    present = [(m, index[n]) for m, n in enumerate(markerset.names) if n in index]
    if present:
        mi, ti = np.array(present).T
        obs[:, mi] = markers.positions[:, ti]
    obs[~np.isfinite(obs).all(axis=-1)] = np.nan
    known = set(markerset.names)
    ignored = [n for n in markers.names if n not in known]
    absent = [n for n in markerset.names if n not in index]
    return obs, ignored, absent


def _scale_ratio(obs: np.ndarray, markerset: MarkerSet) -> float | None:
    """Median over marker pairs on the same segment of (observed distance / marker-set distance); None
    where no pair is seen (distances under 2 cm in the set are skipped)."""
    joints = np.array(markerset.joints)
    ratios = []
    for j in np.unique(joints):
        idx = np.flatnonzero(joints == j)
        for a in range(idx.size):
            for b in range(a + 1, idx.size):
                ref = np.linalg.norm(markerset.offsets[idx[a]] - markerset.offsets[idx[b]])
                if ref < 0.02:
                    continue
                d = np.linalg.norm(obs[:, idx[a]] - obs[:, idx[b]], axis=-1)
                d = d[np.isfinite(d)]
                if d.size:
                    ratios.append(np.median(d) / ref)
    return float(np.median(ratios)) if ratios else None


def _spread_ratio(obs: np.ndarray, skeleton: Skeleton, markerset: MarkerSet) -> float | None:
    """Median over frames of the visible markers' RMS distance to their centroid, over the same for the
    marker set on the skeleton's rest pose: about 1 (0.6 to 1.2 as poses go) when the skeleton's units
    agree with the markers', over 2 or under 0.1 when one of them is read in the wrong units (the marker
    offsets, in metres, keep a too small skeleton's markers apart)."""
    from mocap.rotations import quat_identity
    from mocap.solve.ik import marker_positions

    sk = skeleton
    rest = marker_positions(sk, markerset.check(sk), markerset.offsets, quat_identity((1, sk.n_joints)),
                            np.asarray(sk.offsets)[sk.position_joints][None])[0]
    vis = np.isfinite(obs).all(axis=-1)
    ok = vis.sum(axis=1) >= 3
    if not ok.any():
        return None
    o = np.where(vis[..., None], obs, 0.0)[ok]
    v = vis[ok].astype(float)
    n = v.sum(axis=1, keepdims=True)
    cen = o.sum(axis=1) / n
    spread = np.sqrt((np.sum((o - cen[:, None]) ** 2, axis=-1) * v).sum(axis=1) / n[:, 0])
    rc = (v @ rest) / n
    rs = np.sqrt((np.sum((rest[None] - rc[:, None]) ** 2, axis=-1) * v).sum(axis=1) / n[:, 0])
    good = rs > 0
    return float(np.median(spread[good] / rs[good])) if good.any() else None


def _project_to_channels(sk: Skeleton, q: np.ndarray) -> np.ndarray:
    """Local rotations (F, J, 4) brought onto each joint's channel layout: identity without rotation
    channels, the channels' Euler angles (others zeroed) with one or two."""
    from mocap.motion import _Y_TO_Z
    from mocap.rotations import quat_from_euler, quat_to_euler

    q = np.array(q, np.float64, copy=True)
    c = _Y_TO_Z if sk.up == "z" else np.eye(3)
    for j in range(sk.n_joints):
        order = sk.rotation_order(j)
        if len(order) == 3:
            continue
        if not order:
            q[:, j] = (1.0, 0.0, 0.0, 0.0)
            continue
        # In the file's frame the channel letters are the axes: conjugate there and back.
        qf = q[:, j].copy()
        qf[:, 1:] = qf[:, 1:] @ c  # library -> file: v_file = C^T v_lib
        seq = order + "".join(a for a in "XYZ" if a not in order)
        ang = quat_to_euler(qf, seq)
        ang[:, len(order):] = 0.0
        qf = quat_from_euler(ang, seq)
        qf[:, 1:] = qf[:, 1:] @ c.T
        q[:, j] = qf
    return q


def _reset_trajectory_nodes(sk: Skeleton, model, q: np.ndarray, t: np.ndarray):
    """A root trajectory node (no markers, every child with its own position channels: `joint_Root` of
    the professional takes) has no parameters; put it at rest (identity, its offset) and give its pose to
    its children, so the solved body is unchanged and the node does not wander."""
    from mocap.rotations import quat_apply, quat_mul

    q, t = q.copy(), t.copy()
    pidx = {int(j): i for i, j in enumerate(sk.position_joints)}
    for j in np.flatnonzero(model.trajectory_nodes):
        if sk.parents[j] >= 0:
            continue
        qn = q[:, j].copy()
        pn = t[:, pidx[j]].copy() if j in pidx else np.broadcast_to(sk.offsets[j], (q.shape[0], 3))
        for c in np.flatnonzero(sk.parents == j):
            q[:, c] = quat_mul(qn, q[:, c])
            t[:, pidx[int(c)]] = pn + quat_apply(qn, t[:, pidx[int(c)]])
        q[:, j] = (1.0, 0.0, 0.0, 0.0)
        if j in pidx:
            t[:, pidx[j]] = sk.offsets[j]
    return q, t


def _unobserved(model, vis: np.ndarray) -> np.ndarray:
    """(F, J) True where no visible marker lies on the joint's subtree (its rotation is unconstrained)."""
    from mocap.solve.ik import _ancestors

    moves = _ancestors(model.skeleton.parents)[model.marker_joints]  # (M, J)
    seen = (vis.astype(np.float64) @ moves.astype(np.float64)) > 0
    return ~seen


def _fill_in_time(values: np.ndarray, bad: np.ndarray, quaternion: bool) -> np.ndarray:
    """Replace values[bad] (frames, ...) by interpolation between the nearest good frames (slerp for
    quaternions, linear otherwise; held at the ends). No loop over frames."""
    good = ~bad
    if good.all() or not good.any():
        return values
    n = bad.size
    f = np.arange(n)
    prev = np.maximum.accumulate(np.where(good, f, -1))
    nxt = np.minimum.accumulate(np.where(good, f, n)[::-1])[::-1]
    prev_c = np.where(prev < 0, nxt, prev)
    next_c = np.where(nxt >= n, prev_c, nxt)
    span = np.maximum(next_c - prev_c, 1)
    u = np.where(next_c == prev_c, 0.0, (f - prev_c) / span)
    out = values.copy()
    a, b = values[prev_c[bad]], values[next_c[bad]]
    if quaternion:
        from mocap.rotations import quat_slerp

        out[bad] = quat_slerp(a, b, u[bad])
    else:
        out[bad] = a + (b - a) * u[bad].reshape((-1,) + (1,) * (a.ndim - 1))
    return out


def _rest_initial(sk: Skeleton, model, obs: np.ndarray):
    """Rest-pose start: every rotation identity, the root positions shifted so that the rest markers'
    centroid lies on the visible markers' centroid in each frame (last known where none is visible)."""
    from mocap.rotations import quat_identity
    from mocap.solve.ik import marker_positions

    F = obs.shape[0]
    q = quat_identity((F, sk.n_joints))
    t = np.broadcast_to(np.asarray(sk.offsets)[sk.position_joints], (F, len(sk.position_joints), 3)).copy()
    rest = marker_positions(sk, model.marker_joints, model.marker_offsets, q[:1], t[:1])[0]
    vis = np.isfinite(obs).all(axis=-1)
    cnt = vis.sum(axis=1)
    obs0 = np.where(vis[..., None], obs, 0.0)
    shift = (obs0.sum(axis=1) - vis.astype(float) @ rest) / np.maximum(cnt, 1)[:, None]
    shift = _fill_in_time(shift, cnt == 0, False) if (cnt > 0).any() else np.zeros_like(shift)
    roots = [i for i, j in enumerate(sk.position_joints) if sk.parents[j] < 0]
    for i in roots:
        t[:, i] += shift
    return q, t


def _savgol_cubic(x: np.ndarray, w: int) -> np.ndarray:
    """Cubic Savitzky-Golay smoothing of x (F, ...) along axis 0 over w frames (odd, 5 <= w <= F): as
    scipy.signal.savgol_filter(x, w, 3, axis=0, mode="interp") (the first and last w // 2 frames from
    the cubic fitted to the first / last w frames), in numpy: importing scipy.signal costs a second."""
    n, h = x.shape[0], w // 2
    flat = x.reshape(n, -1)
    vander = np.vander(np.arange(-h, h + 1, dtype=np.float64), 4, increasing=True)  # (w, 4)
    fit = np.linalg.pinv(vander)  # (4, w): the cubic's coefficients from w samples
    out = np.empty_like(flat)
    out[h:n - h] = np.lib.stride_tricks.sliding_window_view(flat, w, axis=0) @ fit[0]
    out[:h] = vander[:h] @ (fit @ flat[:w])
    out[n - h:] = vander[h + 1:] @ (fit @ flat[n - w:])
    return out.reshape(x.shape)


def _smooth(q: np.ndarray, t: np.ndarray, window: int):
    """Savitzky-Golay (cubic) smoothing over ``window`` frames of rotations (sign-aligned quaternions,
    renormalised) and positions: a cubic keeps smooth motion's peaks (a moving average would flatten
    them), so the temporal prior removes noise, not motion."""
    from mocap.rotations import quat_continuous

    n = q.shape[0]
    w = min(int(window) | 1, n if n % 2 else n - 1)
    if w < 5:
        return q, t
    qs = _savgol_cubic(quat_continuous(q, axis=0), w)
    qs /= np.linalg.norm(qs, axis=-1, keepdims=True)
    return qs, _savgol_cubic(np.asarray(t, np.float64), w)


def joint_errors(estimate: Motion, truth: Motion) -> np.ndarray:
    """(F, J) distances (skeleton units) between the two motions' world joint positions."""
    return np.linalg.norm(estimate.world_positions() - truth.world_positions(), axis=-1)


# -------------------------------------------------------------------------------------------------- solve


def solve(markers: Markers, skeleton: Skeleton, markerset: MarkerSet, *, static: Markers | None = None,
          fit_skeleton: bool = False, options: SolveOptions | None = None) -> SolveResult:
    """Solve ``markers`` (metres, Z-up) for the joint angles of ``skeleton`` carrying ``markerset``.

    Returns a `SolveResult`: the motion on the (calibrated, with ``fit_skeleton``) skeleton, in the
    input skeleton's units and up axis; frames that do not converge are kept and flagged. Raises
    MocapError when a marker-set joint is missing from the skeleton, no marker of the set is in the take,
    or the take's scale disagrees with the marker set's (units)."""
    from mocap.solve.ik import IKOptions, build_model, marker_positions, solve_frames

    opts = options or SolveOptions()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    warn: list[str] = []
    lib_sk = _library_skeleton(skeleton)
    markerset.check(lib_sk)  # MocapError naming the missing joint
    obs, ignored, absent = _match_markers(markers, markerset)
    if ignored:
        warn.append(f"{len(ignored)} marker(s) in the take are not in the marker set and are ignored: "
                    + ", ".join(ignored))
    if absent:
        warn.append(f"{len(absent)} marker(s) of the marker set are not in the take: " + ", ".join(absent))
    if len(absent) == len(markerset):
        shown = ", ".join(markers.names[:6]) + (", ..." if markers.n_markers > 6 else "")
        raise MocapError(f"none of the marker set's {len(markerset)} markers is in the take "
                         f"(the take has {shown or 'no markers'})")
    # The unit checks are medians: 256 evenly spaced frames decide them as well as every frame does
    # (they were 4 % of a 1,200-frame solve).
    sample = obs[::max(1, -(-obs.shape[0] // 256))]
    ratio = _scale_ratio(sample, markerset)
    if ratio is None and sample.shape[0] < obs.shape[0]:
        ratio = _scale_ratio(obs, markerset)
    if opts.unit_check and ratio is not None and not (1 / opts.unit_check < ratio < opts.unit_check):
        raise MocapError(f"the take's marker distances are {ratio:.3g} times the marker set's: the markers "
                         "and the skeleton / marker set are not in the same units (check the marker file's "
                         "units and --bvh-units)")
    spread = _spread_ratio(sample, lib_sk, markerset)
    if spread is None and sample.shape[0] < obs.shape[0]:
        spread = _spread_ratio(obs, lib_sk, markerset)
    if opts.unit_check and spread is not None and not (0.4 < spread < 1.8):
        raise MocapError(f"the take's markers spread {spread:.3g} times as far as the marker set on the "
                         "skeleton's rest pose: the skeleton and the markers are not in the same units "
                         "(check --bvh-units and the marker file's units)")
    fit_report = None
    mset = markerset
    if fit_skeleton:
        t0 = time.perf_counter()
        try:
            from mocap.solve.subject_calibration import fit_subject
        except ImportError as e:
            raise MocapError(f"subject calibration is not available ({e})") from None
        lib_sk, mset, fit_report = fit_subject(markers, lib_sk, markerset, static=static)
        lib_sk = _library_skeleton(lib_sk)
        mset.check(lib_sk)
        obs, _, _ = _match_markers(markers, mset)
        timings["fit_s"] = time.perf_counter() - t0

    limits = opts.joint_limits
    if isinstance(limits, str):
        if limits not in ("auto", "none"):
            raise ValueError(f"joint_limits must be 'auto', 'none' or JointLimits, not {limits!r}")
        limits = subject_limits(lib_sk) if limits == "auto" else None
    mj = mset.check(lib_sk)
    model = build_model(lib_sk, mj, mset.offsets, mset.weights, limits)
    vis = np.isfinite(obs).all(axis=-1)
    F = obs.shape[0]

    # Initial solution.
    t0 = time.perf_counter()
    initial = opts.initial
    init_flags = None
    q0 = t0_ = None
    if initial in ("auto", "segment-frames"):
        try:
            from mocap.solve.segment_frames import initial_motion_with_flags
        except ImportError:
            if initial == "segment-frames":
                raise
            initial = "rest"
        else:
            take = Markers(mset.names, obs, markers.rate, markers.frames, markers.times)
            init, init_flags = initial_motion_with_flags(take, lib_sk, mset)
            q0, t0_ = init.rotations, init.positions
            initial = "segment-frames"
    ik_opts = IKOptions(robust_scale=opts.robust_scale, rest_prior=opts.rest_prior,
                        limit_weight=opts.limit_weight, max_iterations=opts.max_iterations, chunk=opts.chunk)
    compile_s = solve_s = 0.0
    calls = 0
    if initial == "rest":
        # Warm start: the rest pose for the first chunk, then each chunk from the previous chunk's last
        # solved frame (sequential, so slower: the fallback where segment frames are unavailable).
        qr, tr = _rest_initial(lib_sk, model, obs)
        q0, t0_ = qr.copy(), tr.copy()
        step = ik_opts.small_chunk
        first_opts = replace(ik_opts, first_iterations=ik_opts.max_iterations // 2, initial_lambda=1e-3)
        for s in range(0, F, step):
            e = min(s + step, F)
            if s > 0:
                q0[s:e] = q0[s - 1]
                t0_[s:e] = t0_[s - 1] + (tr[s:e] - tr[s - 1])
            r = solve_frames(model, obs[s:e], q0[s:e], t0_[s:e], first_opts if s == 0 else ik_opts)
            q0[s:e], t0_[s:e] = r.rotations, r.positions
            compile_s += r.compile_s
            solve_s += r.solve_s
        initial = "rest pose, warm-started"
    elif initial != "segment-frames":
        raise ValueError(f"initial must be 'auto', 'segment-frames' or 'rest', not {opts.initial!r}")
    q0 = _project_to_channels(lib_sk, q0)
    q0, t0_ = _reset_trajectory_nodes(lib_sk, model, q0, t0_)
    timings["initial_s"] = time.perf_counter() - t0 - solve_s - compile_s

    # The IK fit, and the optional smoothing pass.
    res = solve_frames(model, obs, q0, t0_, ik_opts)
    compile_s += res.compile_s
    solve_s += res.solve_s
    calls += res.calls
    q, tpos, iters, conv = res.rotations, res.positions, res.iterations.copy(), res.converged.copy()
    if opts.smooth_window and opts.smooth_window > 1 and F > 2:
        # The temporal pass starts at the per-frame optimum, so the prior's pull is a small, nearly linear
        # correction: a plain Gauss-Newton step (no damping to speak of) per round, not an LM run to
        # convergence (which cost as much as the per-frame pass). Frames are flagged by the per-frame pass.
        sm_opts = replace(ik_opts, smooth_weight=opts.smooth_weight,
                          smooth_translation_weight=opts.smooth_translation_weight, first_iterations=1,
                          max_iterations=1, initial_lambda=1e-9)
        for _ in range(max(int(opts.smooth_steps), 0)):
            qs, ts = _smooth(q, tpos, int(opts.smooth_window))
            res2 = solve_frames(model, obs, q, tpos, sm_opts, reference=(qs, ts))
            compile_s += res2.compile_s
            solve_s += res2.solve_s
            q, tpos = res2.rotations, res2.positions
            iters += res2.iterations

    # Fill what no marker constrains, from the neighbouring frames.
    t0 = time.perf_counter()
    unobs = _unobserved(model, vis)
    own_missing = np.zeros_like(unobs)
    for j in np.unique(mj):
        own_missing[:, j] = ~vis[:, mj == j].any(axis=1)
    filled_any = np.zeros(F, bool)
    for j in range(lib_sk.n_joints):
        if unobs[:, j].any() and (~unobs[:, j]).any() and np.isin(j, model.dof_joint):
            q[:, j] = _fill_in_time(q[:, j], unobs[:, j], True)
            filled_any |= unobs[:, j]
    no_markers = ~vis.any(axis=1)
    if no_markers.any() and (~no_markers).any():
        tpos = _fill_in_time(tpos, no_markers, False)
    seg_flag = own_missing | (unobs & np.isin(np.arange(lib_sk.n_joints), model.dof_joint)[None])
    if init_flags is not None:
        seg_flag |= init_flags & np.isin(np.arange(lib_sk.n_joints), np.unique(mj))[None]
    timings["fill_s"] = time.perf_counter() - t0

    # The report.
    est = marker_positions(lib_sk, mj, mset.offsets, q, tpos)
    dist = np.linalg.norm(est - obs, axis=-1)  # NaN where missing
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        frame_rms = np.sqrt(np.nanmean(dist ** 2, axis=1))
        frame_max = np.nanmax(np.where(vis, dist, -np.inf), axis=1)
        marker_rms = np.sqrt(np.nanmean(dist ** 2, axis=0))
        marker_max = np.nanmax(np.where(vis, dist, -np.inf), axis=0)
    frame_max = np.where(np.isfinite(frame_max), frame_max, np.nan)
    marker_max = np.where(np.isfinite(marker_max), marker_max, np.nan)
    fnum = markers.frames

    def fl(a):
        return [v if math.isfinite(v) else None for v in np.asarray(a, float).tolist()]

    flagged = (~conv) | seg_flag.any(axis=1) | no_markers
    not_conv = np.flatnonzero(~conv)
    segs = {lib_sk.names[j]: [int(fnum[f]) for f in np.flatnonzero(seg_flag[:, j])]
            for j in range(lib_sk.n_joints) if seg_flag[:, j].any()}
    if not_conv.size:
        warn.append(f"{not_conv.size} frame(s) did not converge in {opts.max_iterations} iterations "
                    f"(kept, flagged): first {int(fnum[not_conv[0]])}")
    if segs:
        warn.append(f"{int(seg_flag.any(axis=1).sum())} frame(s) have a segment without visible markers "
                    f"(filled from the neighbouring frames, flagged): {', '.join(segs)}")
    all_rms = float(np.sqrt(np.nanmean(dist[vis] ** 2))) if vis.any() else None
    total = time.perf_counter() - t_start
    timings.update(compile_s=compile_s, solve_s=solve_s, total_s=total)
    report = {
        "frames": int(F),
        "rate_hz": float(markers.rate),
        "markers": len(mset),
        "degrees_of_freedom": model.n_dofs,
        "initial": initial,
        "joint_limits": limits is not None,
        "smoothing_window": int(opts.smooth_window),
        "scale_check_ratio": ratio,
        "spread_check_ratio": spread,
        "ignored_markers": ignored,
        "absent_markers": absent,
        "visible_fraction": float(vis.mean()) if vis.size else 0.0,
        "marker_rms_m": all_rms,
        "marker_max_m": float(np.nanmax(frame_max)) if np.isfinite(frame_max).any() else None,
        "per_frame": {"frame": [int(v) for v in fnum], "rms_m": fl(frame_rms), "max_m": fl(frame_max)},
        "per_marker": {n: {"rms_m": fl([marker_rms[i]])[0], "max_m": fl([marker_max[i]])[0],
                           "visible": float(vis[:, i].mean()) if F else 0.0}
                       for i, n in enumerate(mset.names)},
        "frames_flagged": [int(fnum[f]) for f in np.flatnonzero(flagged)],
        "frames_not_converged": [int(fnum[f]) for f in not_conv],
        "frames_without_markers": [int(fnum[f]) for f in np.flatnonzero(no_markers)],
        "segments_filled": segs,
        "iterations": {"mean": float(iters.mean()) if F else 0.0, "max": int(iters.max()) if F else 0,
                       "histogram": {str(int(k)): int(v) for k, v in
                                     zip(*np.unique(iters, return_counts=True), strict=True)}},
        "compile_s": compile_s,
        "solve_s": solve_s,
        "frames_per_s": float(F / solve_s) if solve_s > 0 else None,
        "warnings": warn,
    }
    if fit_report is not None:
        report["calibration"] = fit_report
    motion = Motion(lib_sk, q, tpos, 1.0 / markers.rate)
    out_sk = lib_sk
    if skeleton.up != "z" or skeleton.units != "m":
        motion = change_units(change_up(motion, skeleton.up), skeleton.units)
        out_sk = motion.skeleton
    return SolveResult(motion, out_sk, mset, report, timings)

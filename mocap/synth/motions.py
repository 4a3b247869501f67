"""Built-in motions of the subject: ``walk``, ``jumping-jacks`` and ``rom`` (range of motion).

Every preset is a pure function of (duration in seconds, fps): deterministic (bit-identical for the same
arguments), C2-smooth (positions, velocities and accelerations continuous: pieces are joined with the
quintic smoothstep 6x^5 - 15x^4 + 10x^3 and the bump 64 x^3 (1 - x)^3, whose first two derivatives vanish at
both ends), and inside the subject's joint limits (`mocap.synth.subject.JOINT_LIMITS`).

- ``walk``: a steady walk at 1.2 m/s (stride 1.32 m in 1.1 s, 109 steps/min) counter-clockwise round a
  circle of radius 1.75 m about the origin (so any duration stays in a 4.5 m capture volume), starting at
  (1.75, 0) facing +Y with the left heel strike. Feet are placed by inverse kinematics on footprints 12 cm
  apart, toes out 6 degrees: heel strike with the toes 15 degrees up, roll about the heel to flat (8 % of
  the stride), heel rise from 30 % about the toe joint (the toes stay flat on the floor) to 55 degrees at
  toe-off at 62 %, swing to the next footprint (ankle lifted 7 cm, set down vertically). A foot in
  contact does not move. Pelvis: bob +-1.2 cm (lowest at double support), sway +-2 cm, yaw +-5, roll +-4
  degrees; the trunk counter-rotates, the arms swing +-18 degrees opposite the legs. Knees 22 to 35
  degrees in stance (never locked: the inverse kinematics needs the leg bent), up to 78 in swing.
- ``jumping-jacks``: 1.2 s per jack in place, facing -Y: land on the forefoot (heel 25 degrees up), heels
  down, push off, feet from 20 cm to 66 cm apart (toes out 15 degrees) while the arms go from the sides to
  overhead; both feet leave the floor together for 40 % of the cycle.
- ``rom``: the subject-calibration take. A T-pose, then each joint through its range in turn: neck and
  head, trunk, clavicles, shoulders, elbows, wrists (both sides together), then per leg (the other one
  standing) the hip, the knee and the ankle with the toes; a T-pose again. Ball joints move about all their
  axes at once along a Lissajous path (so functional joint-centre methods such as SCoRE have data), hinges
  flex. Each exercise takes a share of the duration (default 40 s); the pelvis does not move.

`foot_points` gives the heel, ball and toe-tip contact points used by the tests (feet never below the
floor in walk and jumping-jacks, no sliding while in contact).
"""

from __future__ import annotations

import numpy as np

from mocap.motion import Motion
from mocap.rotations import (
    quat_apply,
    quat_conj,
    quat_from_axis_angle,
    quat_from_euler,
    quat_from_matrix,
    quat_mul,
)
from mocap.skeleton import Skeleton
from mocap.synth.subject import JOINT_LIMITS, angles_to_rotations, rest_positions, subject_skeleton

__all__ = ["DEFAULT_DURATION", "PRESETS", "foot_points", "jumping_jacks", "make_motion", "rom", "walk"]

DEFAULT_DURATION = {"walk": 10.0, "jumping-jacks": 8.0, "rom": 40.0}
DEFAULT_FPS = 120.0

# Contact points in the foot's frame (from the ankle joint) and the toe's frame (from the toe joint).
_HEEL = np.array([0.0, 0.05, -0.08])  # bottom of the heel
_BALL = np.array([0.0, 0.0, -0.025])  # under the toe joint (ball of the foot), in the toe frame
_TIP = np.array([0.0, -0.06, -0.025])  # bottom of the toe tip, in the toe frame


# ------------------------------------------------------------------------------------------------ shapes


def smoothstep(x):
    """Quintic 6x^5 - 15x^4 + 10x^3 on [0, 1] (0 before, 1 after): C2, zero slope and curvature at ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def bump(x):
    """64 x^3 (1 - x)^3 on [0, 1], 0 outside: C2, peak 1 at x = 0.5."""
    x = np.clip(x, 0.0, 1.0)
    return 64.0 * (x * (1.0 - x)) ** 3


def early_bump(x, m=5):
    """x^3 (1 - x)^m on [0, 1] scaled to peak 1 (at x = 3 / (3 + m)), 0 outside: C2, skewed early."""
    x = np.clip(x, 0.0, 1.0)
    peak = 3.0 / (3.0 + m)
    return (x / peak) ** 3 * ((1.0 - x) / (1.0 - peak)) ** m


def _envelope(u, edge=0.2):
    """Flat-top window on [0, 1]: rises over ``edge``, 1 in the middle, falls over the last ``edge``."""
    return smoothstep(u / edge) * smoothstep((1.0 - u) / edge)


def _frame_times(duration: float, fps: float) -> np.ndarray:
    duration, fps = float(duration), float(fps)
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, not {duration!r}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, not {fps!r}")
    return np.arange(int(round(duration * fps)) + 1) / fps


def _rot_z(angle):
    return quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), angle)


def _rot_x(angle):
    return quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), angle)


# ---------------------------------------------------------------------------------------------- the feet


def _foot_pose(ankle0, yaw, pitch, pivot):
    """Ankle position and foot rotation for a footprint (flat-foot ankle position ``ankle0`` (..., 3),
    ``yaw`` rad) pitched by ``pitch`` rad (toes up > 0) about ``pivot`` (..., 3) in the foot frame."""
    qy = _rot_z(yaw)
    qf = quat_mul(qy, _rot_x(-pitch))
    centre = ankle0 + quat_apply(qy, pivot)
    return centre - quat_apply(qf, pivot), qf


def _foot_track(t, toe_offset, on, off, ankle0, yaw, land_pitch, land_time, push_pitch, push_time, lift,
                point_toes=0.0, early=0.0, hold=0.0, settle=0.0, skew=5):
    """Ankle positions (F, 3), foot world rotations (F, 4) and toe extension (F,) rad of one foot.

    Stance i lasts [on[i], off[i]] on the footprint (ankle0[i], yaw[i]): it lands pitched by
    ``land_pitch`` (about the heel if > 0, else about the toe joint) and rolls flat over ``land_time`` s,
    then pushes off, pitching to ``push_pitch`` (< 0) about the toe joint over the last ``push_time`` s.
    The toes stay flat on the floor while the heel is up. Between stances the foot swings to the next
    footprint: the ankle moves along the straight line, lifted by ``lift`` m (`early_bump` with ``skew``:
    at 37.5 % of the swing for 5, as a knee flexing after toe-off lifts it; 3 is symmetric) and ``settle`` m
    (at 62.5 %, so that the foot comes down from above). Its horizontal progress is smoothstep(w),
    w = x + early x (1 - x)^2 with x = tau / (1 - hold): ``early`` (0 to 3) speeds up the start; the foot
    arrives ``hold`` of the swing before it lands and sets down vertically."""
    i = np.clip(np.searchsorted(on, t, side="right") - 1, 0, len(on) - 2)
    heel, mtp = np.broadcast_to(_HEEL, (t.size, 3)), np.broadcast_to(toe_offset, (t.size, 3))
    land_pivot = heel if land_pitch > 0 else mtp

    def stance(k, tt):
        a = land_pitch * (1.0 - smoothstep((tt - on[k]) / land_time))
        b = push_pitch * smoothstep((tt - (off[k] - push_time)) / push_time)
        landing = tt - on[k] < land_time
        pitch = np.where(landing, a, b)
        pos, q = _foot_pose(ankle0[k], yaw[k], pitch, np.where(landing[:, None], land_pivot, mtp))
        return pos, q, pitch

    in_stance = t <= off[i]
    p_st, q_st, pitch_st = stance(i, t)
    toe_st = np.maximum(-pitch_st, 0.0)
    # Swing from the end of stance i to the start of stance i + 1.
    p0, _, pitch0 = stance(i, off[i])
    p1, _, pitch1 = stance(i + 1, on[i + 1])
    tau = np.clip((t - off[i]) / (on[i + 1] - off[i]), 0.0, 1.0)
    s = smoothstep(tau)
    x = np.clip(tau / (1.0 - hold), 0.0, 1.0)
    pos = p0 + smoothstep(x + early * x * (1.0 - x) ** 2)[:, None] * (p1 - p0)
    pos[:, 2] = (p0[:, 2] + s * (p1[:, 2] - p0[:, 2]) + lift * early_bump(tau, skew)
                 + settle * early_bump(1.0 - tau))
    dyaw = np.angle(np.exp(1j * (yaw[i + 1] - yaw[i])))
    pitch = pitch0 + s * (pitch1 - pitch0) - point_toes * bump(tau) ** 2
    q_sw = quat_mul(_rot_z(yaw[i] + s * dyaw), _rot_x(-pitch))
    toe0, toe1 = np.maximum(-pitch0, 0.0), np.maximum(-pitch1, 0.0)
    toe_sw = toe0 + s * (toe1 - toe0)
    return (np.where(in_stance[:, None], p_st, pos), np.where(in_stance[:, None], q_st, q_sw),
            np.where(in_stance, toe_st, toe_sw))


def _leg_ik(sk: Skeleton, root_q, root_p, side: str, ankle, foot_q):
    """Local rotations (hip, knee, ankle) that put the ankle joint at ``ankle`` (F, 3) with the foot at
    world rotation ``foot_q`` (F, 4); the knee bends forward, in the plane that holds the foot's lateral
    axis perpendicular. Assumes the subject's straight leg (thigh and shank along -z, knee about x).
    RuntimeError if a target is out of reach (the presets keep the knee bent by at least 10 degrees)."""
    hip_off = sk.offsets[sk.index(side + "UpLeg")]
    a = float(np.linalg.norm(sk.offsets[sk.index(side + "Leg")]))
    b = float(np.linalg.norm(sk.offsets[sk.index(side + "Foot")]))
    hip = root_p + quat_apply(root_q, hip_off)
    v = ankle - hip
    d = np.linalg.norm(v, axis=-1, keepdims=True)
    if (d > (a + b) * (1 - 1e-4)).any():
        raise RuntimeError(f"{side} leg: ankle out of reach ({d.max():.4f} m > {a + b:.4f} m)")
    u = v / d
    n = quat_apply(foot_q, np.array([1.0, 0.0, 0.0]))
    n = n - np.sum(n * u, axis=-1, keepdims=True) * u
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    f = np.cross(u, n)
    d = d[..., 0]
    alpha = np.arccos(np.clip((a * a + d * d - b * b) / (2 * a * d), -1, 1))
    kappa = np.pi - np.arccos(np.clip((a * a + b * b - d * d) / (2 * a * b), -1, 1))
    thigh = np.cos(alpha)[:, None] * u + np.sin(alpha)[:, None] * f
    q_thigh = quat_from_matrix(np.stack([n, np.cross(-thigh, n), -thigh], axis=-1))
    hip_q = quat_mul(quat_conj(root_q), q_thigh)
    knee_q = _rot_x(kappa)
    ankle_q = quat_mul(quat_conj(quat_mul(q_thigh, knee_q)), foot_q)
    return hip_q, knee_q, ankle_q


def _assemble(sk: Skeleton, angles, root_q, root_p, legs, fps) -> Motion:
    """Motion from anatomical angles (F, J, 3) degrees, overriding the legs with IK results: ``legs`` maps
    side -> (ankle (F, 3), foot rotation (F, 4), toe extension (F,) rad)."""
    rot = angles_to_rotations(angles, sk)
    rot[:, sk.index("Hips")] = root_q
    for side, (ankle, foot_q, toe) in legs.items():
        hip_q, knee_q, ankle_q = _leg_ik(sk, root_q, root_p, side, ankle, foot_q)
        rot[:, sk.index(side + "UpLeg")] = hip_q
        rot[:, sk.index(side + "Leg")] = knee_q
        rot[:, sk.index(side + "Foot")] = ankle_q
        rot[:, sk.index(side + "ToeBase")] = _rot_x(-toe)
    return Motion(sk, rot, root_p[:, None, :], 1.0 / float(fps))


def _angle_array(sk: Skeleton, n_frames: int, values: dict) -> np.ndarray:
    """(F, J, 3) degrees from {joint: (F, 3) or (3,) angles}; joints not given are 0."""
    out = np.zeros((n_frames, sk.n_joints, 3))
    for name, v in values.items():
        out[:, sk.index(name)] = v
    return out


def _stack(*columns):
    return np.stack(np.broadcast_arrays(*columns), axis=-1)


# ---------------------------------------------------------------------------------------------------- walk

_WALK = dict(radius=1.75, speed=1.2, period=1.1, half_width=0.06, toe_out=6.0, lead=0.30, heel_pitch=15.0,
             toe_off_pitch=55.0, rocker=0.08, heel_off=0.30, toe_off=0.62, lift=0.07, height=0.92,
             bob=0.012, sway=0.02, pelvis_yaw=5.0, pelvis_roll=4.0, arm_swing=18.0, early=0.5, hold=0.03,
             settle=0.03)


def walk(duration: float = DEFAULT_DURATION["walk"], fps: float = DEFAULT_FPS) -> Motion:
    """The subject walking round a circle (see the module doc); metres, Z-up, ``fps`` frames per second."""
    sk = subject_skeleton()
    t = _frame_times(duration, fps)
    w = _WALK
    r, v, period = w["radius"], w["speed"], w["period"]
    phase = 2 * np.pi * t / period
    theta = v * t / r  # angle round the circle; heading (facing direction) is theta + pi
    inward = -np.stack([np.cos(theta), np.sin(theta), 0 * t], axis=-1)  # the subject's left
    root_p = (r * np.stack([np.cos(theta), np.sin(theta), 0 * t], axis=-1)
              + w["sway"] * np.sin(phase)[:, None] * inward)
    root_p[:, 2] = w["height"] - w["bob"] * np.cos(2 * phase)
    yaw = theta + np.pi - np.deg2rad(w["pelvis_yaw"]) * np.cos(phase)
    tilt = np.deg2rad(1.5) * np.sin(2 * phase)
    roll = -np.deg2rad(w["pelvis_roll"]) * np.sin(phase)
    root_q = quat_from_euler(np.stack([yaw, tilt, roll], axis=-1), "ZXY")
    ankle_z = rest_positions(sk)[sk.index("LeftFoot"), 2]
    toe_offset = sk.offsets[sk.index("LeftToeBase")]
    legs = {}
    for side, sgn, lag in (("Left", 1.0, 0.0), ("Right", -1.0, 0.5)):
        k = np.arange(-2, int(np.ceil(t[-1] / period)) + 3)
        on = (k + lag) * period
        off = on + w["toe_off"] * period
        th = (v * on + w["lead"]) / r
        rad = r - sgn * w["half_width"]
        ankle0 = np.stack([rad * np.cos(th), rad * np.sin(th), np.full_like(th, ankle_z)], axis=-1)
        fyaw = th + np.pi + sgn * np.deg2rad(w["toe_out"])
        legs[side] = _foot_track(t, toe_offset, on, off, ankle0, fyaw, np.deg2rad(w["heel_pitch"]),
                                 w["rocker"] * period, -np.deg2rad(w["toe_off_pitch"]),
                                 (w["toe_off"] - w["heel_off"]) * period, w["lift"], early=w["early"],
                                 hold=w["hold"], settle=w["settle"])
    c = np.cos(phase)
    spine_twist = 1.6 * w["pelvis_yaw"] / 3 * c
    spine = _stack(1.0, 0.8 * w["pelvis_roll"] / 3 * np.sin(phase), spine_twist)
    head = _stack(-1.0, 0.0, -0.3 * w["pelvis_yaw"] * c + 3.0)
    arm_l = _stack(-78.0, -w["arm_swing"] * c, 5.0)
    arm_r = _stack(-78.0, w["arm_swing"] * c, 5.0)
    angles = _angle_array(sk, t.size, {
        "Spine": spine, "Spine1": spine, "Spine2": spine, "Neck": head, "Head": head,
        "LeftArm": arm_l, "RightArm": arm_r,
        "LeftForeArm": _stack(20.0 - 8.0 * c, 10.0, 0.0), "RightForeArm": _stack(20.0 + 8.0 * c, 10.0, 0.0),
        "LeftHand": _stack(5.0, 0.0, 0.0), "RightHand": _stack(5.0, 0.0, 0.0),
    })
    return _assemble(sk, angles, root_q, root_p, legs, fps)


# ------------------------------------------------------------------------------------------- jumping jacks

_JACKS = dict(period=1.2, together=0.10, apart=0.33, toe_out=15.0, flight=(0.10, 0.35, 0.60, 0.85),
              land_pitch=25.0, land=0.10, push=0.10, lift=0.03, point_toes=10.0, height_together=1.0,
              height_apart=0.965, hop=0.05, dip=0.07, hold=0.1, settle=0.02)


def jumping_jacks(duration: float = DEFAULT_DURATION["jumping-jacks"], fps: float = DEFAULT_FPS) -> Motion:
    """The subject doing jumping jacks in place at the origin, facing -Y (see the module doc)."""
    sk = subject_skeleton()
    t = _frame_times(duration, fps)
    w = _JACKS
    period = w["period"]
    f0, f1, f2, f3 = w["flight"]
    ph = t / period
    k = np.floor(ph)
    x = ph - k
    spread = smoothstep((x - f0) / (f1 - f0)) - smoothstep((x - f2) / (f3 - f2))  # 0 together, 1 apart
    flight = bump((x - f0) / (f1 - f0)) + bump((x - f2) / (f3 - f2))
    stance = bump((x - f1) / (f2 - f1)) + bump((x - f3) / (1 + f0 - f3)) + bump((x + 1 - f3) / (1 + f0 - f3))
    root_p = np.zeros((t.size, 3))
    root_p[:, 2] = (w["height_together"] + (w["height_apart"] - w["height_together"]) * spread
                    + w["hop"] * flight - w["dip"] * stance)
    root_q = np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0]), (t.size, 4)).copy()
    ankle_z = rest_positions(sk)[sk.index("LeftFoot"), 2]
    toe_offset = sk.offsets[sk.index("LeftToeBase")]
    cycles = np.arange(-2, int(np.ceil(t[-1] / period)) + 3)
    # Stances alternate together (centred on whole cycles) and apart (between the flights).
    on = np.ravel(np.stack([cycles + f3 - 1, cycles + f1], axis=-1)) * period
    off = np.ravel(np.stack([cycles + f0, cycles + f2], axis=-1)) * period
    legs = {}
    for side, sgn in (("Left", 1.0), ("Right", -1.0)):
        xs = np.ravel(np.stack([np.full(cycles.size, w["together"]), np.full(cycles.size, w["apart"])], -1))
        ankle0 = np.stack([sgn * xs, 0 * xs, np.full_like(xs, ankle_z)], axis=-1)
        fyaw = np.ravel(np.stack([0 * cycles, sgn * np.deg2rad(w["toe_out"]) + 0 * cycles], -1))
        legs[side] = _foot_track(t, toe_offset, on, off, ankle0, fyaw, -np.deg2rad(w["land_pitch"]),
                                 w["land"] * period, -np.deg2rad(w["land_pitch"]), w["push"] * period,
                                 w["lift"], np.deg2rad(w["point_toes"]), hold=w["hold"], settle=w["settle"],
                                 skew=3)
    arm = _stack(-80.0 + 160.0 * spread, 5.0 * spread, 0.0)
    clav = _stack(22.0 * spread, 0.0, 10.0 * spread)
    trunk = _stack(2.0 - 4.0 * spread, 0.0, 0.0)
    elbow = _stack(15.0 - 5.0 * spread, 0.0, 0.0)
    angles = _angle_array(sk, t.size, {
        "Spine": trunk, "Spine1": trunk, "Spine2": trunk, "Neck": _stack(3.0 * flight, 0.0, 0.0),
        "LeftShoulder": clav, "RightShoulder": clav, "LeftArm": arm, "RightArm": arm,
        "LeftForeArm": elbow, "RightForeArm": elbow, "LeftHand": _stack(10.0 * spread, 0, 0),
        "RightHand": _stack(10.0 * spread, 0, 0),
    })
    return _assemble(sk, angles, root_q, root_p, legs, fps)


# ----------------------------------------------------------------------------------------------------- rom


def _full(joint: str, scale: float = 0.85):
    """(base, lo, hi) sweeping ``scale`` of the joint's range about the rest pose."""
    r = JOINT_LIMITS[joint]
    return (0.0, 0.0, 0.0), tuple(scale * v for v in r.lo), tuple(scale * v for v in r.hi)


def _hold(*base):
    return base, base, base


def _exercises():
    """(weight, {joint: (base, lo, hi)}) per exercise, angles in degrees (see `rom`)."""
    both = ("Left", "Right")
    ex = [
        (1.0, {}),
        (2.0, {"Neck": _full("Neck"), "Head": _full("Head")}),
        (2.0, {"Spine": _full("Spine"), "Spine1": _full("Spine1"), "Spine2": _full("Spine2")}),
        (1.5, {s + "Shoulder": _full("LeftShoulder") for s in both}),
        (3.0, {s + "Arm": _full("LeftArm") for s in both}),
        (1.5, {s + "ForeArm": _full("LeftForeArm") for s in both}),
        (1.5, {s + "Hand": _full("LeftHand") for s in both}),
    ]
    for s in both:  # thigh raised with the shank vertical (foot level, off the floor), then the sweeps
        ex += [
            (3.0, {s + "UpLeg": ((60, 0, 0), (-20, -10, -35), (90, 40, 35)), s + "Leg": _hold(60, 0, 0)}),
            (1.5, {s + "UpLeg": _hold(45, 0, 0), s + "Leg": ((45, 0, 0), (0, 0, 0), (130, 0, 0))}),
            (2.0, {s + "UpLeg": _hold(60, 0, 0), s + "Leg": _hold(60, 0, 0), s + "Foot": _full("LeftFoot"),
                   s + "ToeBase": ((0, 0, 0), (-35, 0, 0), (60, 0, 0))}),
        ]
    ex.append((1.0, {}))
    return ex


def rom(duration: float = DEFAULT_DURATION["rom"], fps: float = DEFAULT_FPS) -> Motion:
    """Range-of-motion calibration take (see the module doc), standing at the origin facing -Y.

    Each exercise e owns a share of the duration (its weight); in local time u in [0, 1] a joint's
    angles are hold(u) base + sweep(u) (g(u) - base), g(u) = (lo + hi) / 2 + (hi - lo) / 2 sin(2 pi f u +
    phase) with f = (1, 2, 3) per angle: hold rises over the first and falls over the last 15 %, sweep
    inside it (full over 30 to 70 %), so poses and sweeps stay inside [lo, hi] and the limits."""
    sk = subject_skeleton()
    t = _frame_times(duration, fps)
    ex = _exercises()
    weights = np.array([e[0] for e in ex])
    bounds = np.concatenate(([0.0], np.cumsum(weights) / weights.sum())) * t[-1]
    angles = np.zeros((t.size, sk.n_joints, 3))
    freq = np.array([1.0, 2.0, 3.0])
    shift = np.array([0.0, np.pi / 2, 0.0])
    for e, (_, joints) in enumerate(ex):
        u = np.clip((t - bounds[e]) / (bounds[e + 1] - bounds[e]), 0.0, 1.0)
        inside = ((t >= bounds[e]) & (t <= bounds[e + 1]))[:, None]
        hold = _envelope(u, 0.15)[:, None]
        sweep = (smoothstep((u - 0.15) / 0.15) * smoothstep((0.85 - u) / 0.15))[:, None]
        wave = np.sin(2 * np.pi * freq * u[:, None] + shift)
        for name, (base, lo, hi) in joints.items():
            base, lo, hi = (np.asarray(v, float) for v in (base, lo, hi))
            g = (lo + hi) / 2 + (hi - lo) / 2 * wave
            angles[:, sk.index(name)] += np.where(inside, hold * base + sweep * (g - base), 0.0)
    root_p = np.broadcast_to(sk.offsets[sk.index("Hips")], (t.size, 3)).copy()
    rot = angles_to_rotations(angles, sk)
    return Motion(sk, rot, root_p[:, None, :], 1.0 / float(fps))


PRESETS = {"walk": walk, "jumping-jacks": jumping_jacks, "rom": rom}


def make_motion(name: str, duration: float | None = None, fps: float = DEFAULT_FPS) -> Motion:
    """The preset ``name`` ('walk', 'jumping-jacks', 'rom') for ``duration`` s (default per preset)."""
    if name not in PRESETS:
        raise ValueError(f"unknown motion {name!r}; expected one of {', '.join(PRESETS)}")
    return PRESETS[name](DEFAULT_DURATION[name] if duration is None else duration, fps)


def foot_points(motion: Motion) -> tuple[np.ndarray, tuple[str, ...]]:
    """(F, 6, 3) world positions (metres) of the heel, ball and toe-tip contact points of both feet of the
    subject, and their names ('LeftHeel', 'LeftBall', 'LeftTip', 'RightHeel', ...)."""
    sk = motion.skeleton
    wq, wp = motion.forward_kinematics()
    pts, names = [], []
    for side in ("Left", "Right"):
        f, toe = sk.index(side + "Foot"), sk.index(side + "ToeBase")
        pts += [wp[:, f] + quat_apply(wq[:, f], _HEEL), wp[:, toe] + quat_apply(wq[:, toe], _BALL),
                wp[:, toe] + quat_apply(wq[:, toe], _TIP)]
        names += [side + "Heel", side + "Ball", side + "Tip"]
    return np.stack(pts, axis=1), tuple(names)

"""The built-in subject: a 1.75 m adult skeleton, its Plug-in Gait full-body marker set and joint limits.

Library frame (metres, Z-up). At rest (all rotations identity) the subject stands in a T-pose facing -Y,
its left side towards +X, feet flat on the floor (z = 0), arms horizontal with the palms down.

Skeleton: 22 joints (Hips, Spine, Spine1, Spine2, Neck, Head, {Left,Right}{Shoulder, Arm, ForeArm, Hand,
UpLeg, Leg, Foot, ToeBase}) and 5 end sites (head top, finger tips, toe tips). Channels, as the BVH file
stores them (Y-up, ZXY Euler order): the Hips have 6 (3 positions, 3 rotations), knees and toes are
hinges (Xrotation), elbows have flexion and pronation (Yrotation Xrotation), every other joint has 3
rotations: 56 rotational + 3 translational = 59 degrees of freedom.

Joint limits (`JOINT_LIMITS`): per joint three anatomical angles, the intrinsic Euler angles of its local
rotation about signed library axes (see `JointRange`); `joint_angles` decomposes rotations into them.
Right-side joints mirror the left (angles about Y and Z change sign), so the same numbers mean the same
movement on both sides.

Package data ``mocap/data/skeleton.bvh`` (centimetres, Y-up, one rest frame) and ``markerset.toml`` are
written from this module: ``python -m mocap.synth.subject --write-data``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mocap.markerset import MarkerSet
from mocap.skeleton import Skeleton

__all__ = [
    "DATA_DIR",
    "JOINT_LIMITS",
    "JointRange",
    "angles_to_rotations",
    "format_data",
    "joint_angles",
    "limit_arrays",
    "limit_violations",
    "load_markerset",
    "load_skeleton",
    "rest_positions",
    "subject_markerset",
    "subject_skeleton",
    "write_data",
]

DATA_DIR = Path(__file__).resolve().parents[1] / "data"
HEIGHT = 1.75

_ROOT = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
_BALL = ("Zrotation", "Xrotation", "Yrotation")
_HINGE_X = ("Xrotation",)
_ELBOW = ("Yrotation", "Xrotation")  # file frame: Y is the library's Z (flexion), X the forearm's axis

# (name, parent, offset in metres (library frame, left side), channels); right limbs mirror the left.
_TRUNK = (
    ("Hips", None, (0.0, 0.0, 0.97), _ROOT),
    ("Spine", "Hips", (0.0, 0.0, 0.10), _BALL),
    ("Spine1", "Spine", (0.0, 0.0, 0.12), _BALL),
    ("Spine2", "Spine1", (0.0, 0.0, 0.12), _BALL),
    ("Neck", "Spine2", (0.0, 0.0, 0.17), _BALL),
    ("Head", "Neck", (0.0, 0.0, 0.11), _BALL),
)
_ARM = (
    ("Shoulder", "Spine2", (0.03, -0.01, 0.11), _BALL),
    ("Arm", "Shoulder", (0.15, 0.01, -0.02), _BALL),
    ("ForeArm", "Arm", (0.29, 0.0, 0.0), _ELBOW),
    ("Hand", "ForeArm", (0.25, 0.0, 0.0), _BALL),
)
_LEG = (
    ("UpLeg", "Hips", (0.09, 0.0, -0.05), _BALL),
    ("Leg", "UpLeg", (0.0, 0.0, -0.42), _HINGE_X),
    ("Foot", "Leg", (0.0, 0.0, -0.42), _BALL),
    ("ToeBase", "Foot", (0.0, -0.145, -0.055), _HINGE_X),
)
_ENDS = (("Head", (0.0, -0.01, 0.16)), ("Hand", (0.18, 0.0, 0.0)), ("ToeBase", (0.0, -0.06, -0.005)))

# Markers: (name, joint, rest position in the world, metres). Left side; R markers mirror L (x -> -x)
# except where _ASYMMETRIC gives the right one (Plug-in Gait places UPA, THI and TIB at different
# heights left and right so that labelling can tell the sides apart).
_MARKERS_MID = (
    ("C7", "Spine2", (0.0, 0.095, 1.455)),
    ("T10", "Spine1", (0.0, 0.110, 1.240)),
    ("CLAV", "Spine2", (0.0, -0.080, 1.435)),
    ("STRN", "Spine1", (0.0, -0.125, 1.260)),
    ("RBAK", "Spine2", (-0.075, 0.115, 1.370)),
)
_MARKERS_LEFT = (
    ("FHD", "Head", (0.055, -0.105, 1.695)),
    ("BHD", "Head", (0.055, 0.085, 1.680)),
    ("SHO", "Shoulder", (0.185, 0.000, 1.455)),
    ("UPA", "Arm", (0.300, 0.035, 1.440)),
    ("ELB", "Arm", (0.470, 0.005, 1.445)),
    ("FRM", "ForeArm", (0.600, 0.030, 1.430)),
    ("WRA", "ForeArm", (0.715, -0.040, 1.400)),
    ("WRB", "ForeArm", (0.715, 0.040, 1.400)),
    ("FIN", "Hand", (0.800, 0.000, 1.425)),
    ("ASI", "Hips", (0.125, -0.070, 0.995)),
    ("PSI", "Hips", (0.045, 0.100, 1.025)),
    ("THI", "UpLeg", (0.160, -0.010, 0.680)),
    ("KNE", "UpLeg", (0.140, 0.000, 0.505)),
    ("TIB", "Leg", (0.140, -0.015, 0.280)),
    ("ANK", "Leg", (0.133, 0.005, 0.075)),
    ("HEE", "Foot", (0.090, 0.068, 0.060)),
    ("TOE", "Foot", (0.090, -0.125, 0.060)),
)
_ASYMMETRIC = {"RUPA": (-0.330, 0.035, 1.440), "RTHI": (-0.160, -0.010, 0.640),
               "RTIB": (-0.140, -0.015, 0.320)}
_MARKER_ORDER = ("LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAK LSHO LUPA LELB LFRM LWRA LWRB LFIN RSHO RUPA "
                 "RELB RFRM RWRA RWRB RFIN LASI RASI LPSI RPSI LTHI LKNE LTIB LANK LHEE LTOE RTHI RKNE RTIB "
                 "RANK RHEE RTOE").split()
MARKERSET_NAME = "mocap subject: Plug-in Gait full body, 39 markers"


class JointRange(NamedTuple):
    """Anatomical angles of one joint: its local rotation is q = q(s0·a0 about order[0]) · q(s1·a1 about
    order[1]) · q(s2·a2 about order[2]) (intrinsic, library axes, degrees); [lo, hi] bounds each angle
    (lo == hi == 0: not a degree of freedom)."""

    order: str
    signs: tuple[int, int, int]
    labels: tuple[str, str, str]
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


_SPINE_LABELS = ("flexion", "lateral bend (left)", "axial rotation (left)")
_LIMITS_LEFT = {
    "Hips": JointRange("ZXY", (1, 1, 1), ("yaw (left)", "tilt (forward)", "roll (top to the left)"),
                       (-180, -30, -30), (180, 30, 30)),
    "Spine": JointRange("XYZ", (1, 1, 1), _SPINE_LABELS, (-15, -15, -15), (30, 15, 15)),
    "Spine1": JointRange("XYZ", (1, 1, 1), _SPINE_LABELS, (-15, -15, -15), (30, 15, 15)),
    "Spine2": JointRange("XYZ", (1, 1, 1), _SPINE_LABELS, (-15, -15, -15), (30, 15, 15)),
    "Neck": JointRange("XYZ", (1, 1, 1), _SPINE_LABELS, (-40, -30, -45), (40, 30, 45)),
    "Head": JointRange("XYZ", (1, 1, 1), _SPINE_LABELS, (-30, -20, -40), (30, 20, 40)),
    "Shoulder": JointRange("YZX", (-1, -1, 1), ("elevation", "protraction", "axial rotation"),
                           (-10, -20, -15), (30, 25, 30)),
    "Arm": JointRange("YZX", (-1, -1, 1), ("abduction from the T-pose (-90: arm down)", "flexion (forward)",
                                           "internal rotation"), (-95, -40, -70), (85, 80, 80)),
    "ForeArm": JointRange("ZXY", (-1, 1, 1), ("flexion", "pronation", "-"), (-5, -80, 0), (145, 80, 0)),
    "Hand": JointRange("YZX", (1, -1, 1), ("flexion", "radial deviation", "twist"), (-70, -35, -15),
                       (80, 25, 15)),
    "UpLeg": JointRange("XYZ", (-1, -1, -1), ("flexion", "abduction", "internal rotation"), (-30, -25, -40),
                        (120, 45, 40)),
    "Leg": JointRange("XYZ", (1, 1, 1), ("flexion", "-", "-"), (-5, 0, 0), (140, 0, 0)),
    "Foot": JointRange("XYZ", (-1, 1, -1), ("dorsiflexion", "inversion", "adduction"), (-50, -20, -25),
                       (30, 30, 25)),
    "ToeBase": JointRange("XYZ", (-1, 1, 1), ("extension (toes up)", "-", "-"), (-40, 0, 0), (70, 0, 0)),
}


def _mirror_range(r: JointRange) -> JointRange:
    signs = tuple(s * (-1 if a in "YZ" else 1) for s, a in zip(r.signs, r.order, strict=True))
    return r._replace(signs=signs)


def _joint_table():
    rows = [(n, p, off, ch) for n, p, off, ch in _TRUNK]
    trunk = {r[0] for r in _TRUNK}
    for limb in (_ARM, _LEG):
        for side, sx in (("Left", 1.0), ("Right", -1.0)):
            for n, p, off, ch in limb:
                rows.append((side + n, p if p in trunk else side + p, (sx * off[0], off[1], off[2]), ch))
    return rows


def subject_skeleton() -> Skeleton:
    """The built-in subject's skeleton (metres, Z-up; rest pose: T-pose facing -Y, feet on z = 0)."""
    rows = _joint_table()
    names = [r[0] for r in rows]
    index = {n: i for i, n in enumerate(names)}
    parents = [-1 if r[1] is None else index[r[1]] for r in rows]
    end_parents, end_offsets = [], []
    for joint, off in _ENDS:
        for side, sx in (("Left", 1.0), ("Right", -1.0)) if joint != "Head" else (("", 1.0),):
            end_parents.append(index[side + joint])
            end_offsets.append((sx * off[0], off[1], off[2]))
    order = np.argsort(end_parents, kind="stable")
    return Skeleton(tuple(names), parents, [r[2] for r in rows], tuple(r[3] for r in rows),
                    np.array(end_parents)[order], np.array(end_offsets)[order], units="m", up="z")


def rest_positions(skeleton: Skeleton) -> np.ndarray:
    """(J, 3) joint positions at rest (identity rotations): the running sum of offsets."""
    p = np.zeros((skeleton.n_joints, 3))
    for j, par in enumerate(skeleton.parents):
        p[j] = skeleton.offsets[j] + (p[par] if par >= 0 else 0.0)
    return p


def _marker_rows():
    trunk = {r[0] for r in _TRUNK}
    rows = {n: (j, pos) for n, j, pos in _MARKERS_MID}
    for n, j, pos in _MARKERS_LEFT:
        rows["L" + n] = (j if j in trunk else "Left" + j, pos)
        mirrored = _ASYMMETRIC.get("R" + n, (-pos[0], pos[1], pos[2]))
        rows["R" + n] = (j if j in trunk else "Right" + j, mirrored)
    return [(n, *rows[n]) for n in _MARKER_ORDER]


def subject_markerset() -> MarkerSet:
    """The 39 Plug-in Gait full-body markers on the subject: offsets (metres) in each joint's frame."""
    sk = subject_skeleton()
    rest = rest_positions(sk)
    rows = _marker_rows()
    joints = tuple(r[1] for r in rows)
    world = np.array([r[2] for r in rows])
    offsets = np.round((world - rest[[sk.index(j) for j in joints]]) * 1e4) / 1e4  # to 0.1 mm
    return MarkerSet(tuple(r[0] for r in rows), joints, offsets, None, MARKERSET_NAME)


# ------------------------------------------------------------------------------------------- joint limits


def _limits_for(name: str) -> JointRange:
    for side in ("Left", "Right"):
        if name.startswith(side) and name[len(side):] in _LIMITS_LEFT:
            r = _LIMITS_LEFT[name[len(side):]]
            return r if side == "Left" else _mirror_range(r)
    return _LIMITS_LEFT[name]


JOINT_LIMITS: dict[str, JointRange] = {r[0]: _limits_for(r[0]) for r in _joint_table()}


def limit_arrays(skeleton: Skeleton | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(J, 3) lower and upper bounds (degrees) of the anatomical angles, in the skeleton's joint order."""
    names = (skeleton or subject_skeleton()).names
    return (np.array([JOINT_LIMITS[n].lo for n in names], float),
            np.array([JOINT_LIMITS[n].hi for n in names], float))


def _groups(names):
    groups: dict[str, list[int]] = {}
    for j, n in enumerate(names):
        groups.setdefault(JOINT_LIMITS[n].order, []).append(j)
    signs = np.array([JOINT_LIMITS[n].signs for n in names], float)
    return groups, signs


def joint_angles(rotations: np.ndarray, skeleton: Skeleton | None = None) -> np.ndarray:
    """(..., J, 3) anatomical angles in degrees of the local rotations (..., J, 4) (see `JointRange`)."""
    from mocap.rotations import quat_to_euler

    names = (skeleton or subject_skeleton()).names
    rotations = np.asarray(rotations, dtype=np.float64)
    groups, signs = _groups(names)
    out = np.empty(rotations.shape[:-1] + (3,))
    for order, joints in groups.items():
        out[..., joints, :] = quat_to_euler(rotations[..., joints, :], order, degrees=True)
    return out * signs


def angles_to_rotations(angles: np.ndarray, skeleton: Skeleton | None = None) -> np.ndarray:
    """(..., J, 4) local rotations from (..., J, 3) anatomical angles in degrees (see `JointRange`)."""
    from mocap.rotations import quat_from_euler

    names = (skeleton or subject_skeleton()).names
    angles = np.asarray(angles, dtype=np.float64)
    groups, signs = _groups(names)
    out = np.empty(angles.shape[:-1] + (4,))
    signed = angles * signs
    for order, joints in groups.items():
        out[..., joints, :] = quat_from_euler(signed[..., joints, :], order, degrees=True)
    return out


def limit_violations(rotations: np.ndarray, skeleton: Skeleton | None = None, tol: float = 1e-6) -> list[str]:
    """Messages for every joint angle of (F, J, 4) local rotations outside `JOINT_LIMITS` by over ``tol``
    degrees (the root's yaw is free); empty when the motion stays inside."""
    sk = skeleton or subject_skeleton()
    a = joint_angles(rotations, sk).reshape(-1, sk.n_joints, 3)
    lo, hi = limit_arrays(sk)
    out = []
    for j, n in enumerate(sk.names):
        for k in range(3):
            below, above = lo[j, k] - a[:, j, k].min(), a[:, j, k].max() - hi[j, k]
            if max(below, above) > tol:
                label = JOINT_LIMITS[n].labels[k]
                out.append(f"{n} {label}: range [{a[:, j, k].min():.3f}, {a[:, j, k].max():.3f}] deg "
                           f"outside the limits [{lo[j, k]:g}, {hi[j, k]:g}]")
    return out


# ---------------------------------------------------------------------------------------- package data


def format_data() -> dict[str, bytes]:
    """The package data files, as this module generates them: {'skeleton.bvh': ..., 'markerset.toml': ...}.

    skeleton.bvh: centimetres, Y-up, one frame of the rest pose at 120 fps. markerset.toml: millimetres."""
    from mocap.io.bvh import format_bvh
    from mocap.io.markerset_toml import format_markerset
    from mocap.motion import Motion
    from mocap.rotations import quat_identity

    sk = subject_skeleton()
    rest = Motion(sk, quat_identity((1, sk.n_joints)), sk.offsets[sk.position_joints][None], 1.0 / 120.0)
    return {"skeleton.bvh": format_bvh(rest, precision=6),
            "markerset.toml": format_markerset(subject_markerset(), units="mm", decimals=2)}


def write_data(folder: str | Path = DATA_DIR) -> list[Path]:
    """Write the package data files into ``folder`` (atomically); returns their paths."""
    from mocap.io.atomic import write_bytes_atomic

    return [write_bytes_atomic(Path(folder) / k, v) for k, v in format_data().items()]


def load_skeleton() -> Skeleton:
    """The shipped ``skeleton.bvh`` read back (metres, Z-up)."""
    from mocap.io.bvh import read_bvh

    return read_bvh(DATA_DIR / "skeleton.bvh").skeleton


def load_markerset() -> MarkerSet:
    """The shipped ``markerset.toml`` read back (offsets in metres)."""
    from mocap.io.markerset_toml import read_markerset

    return read_markerset(DATA_DIR / "markerset.toml")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mocap.synth.subject", description=__doc__.split("\n")[0])
    ap.add_argument("--write-data", nargs="?", const=str(DATA_DIR), metavar="DIR",
                    help=f"write skeleton.bvh and markerset.toml (default folder {DATA_DIR})")
    ap.add_argument("--check", action="store_true", help="exit 1 if the shipped files differ from the code")
    args = ap.parse_args(argv)
    if args.write_data:
        for p in write_data(args.write_data):
            print(p)
    if args.check:
        stale = [k for k, v in format_data().items() if not (DATA_DIR / k).is_file()
                 or (DATA_DIR / k).read_bytes() != v]
        if stale:
            print(f"out of date: {', '.join(stale)} (run python -m mocap.synth.subject --write-data)")
            return 1
    if not (args.write_data or args.check):
        ap.print_help()
    return 0


if __name__ == "__main__":
    sys.exit(main())

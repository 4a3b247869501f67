"""Writes sample_data/walk.bvh: a 22-joint humanoid walking forward for 4 s at 60 fps (procedural gait:
hip, knee and ankle flexion, pelvis bob and sway, counter-swinging arms). Deterministic.

    python sample_data/make_walk.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap.io.bvh import write_bvh  # noqa: E402
from mocap.motion import Motion  # noqa: E402
from mocap.rotations import quat_from_euler  # noqa: E402
from mocap.skeleton import Skeleton  # noqa: E402

# name, parent, offset (cm, Y-up, character facing +Z)
JOINTS = [
    ("Hips", None, (0, 95, 0)),
    ("Spine", "Hips", (0, 10, 0)),
    ("Chest", "Spine", (0, 15, 0)),
    ("Neck", "Chest", (0, 20, 0)),
    ("Head", "Neck", (0, 10, 2)),
    ("LeftShoulder", "Chest", (4, 16, 0)),
    ("LeftArm", "LeftShoulder", (13, 0, 0)),
    ("LeftForeArm", "LeftArm", (27, 0, 0)),
    ("LeftHand", "LeftForeArm", (24, 0, 0)),
    ("RightShoulder", "Chest", (-4, 16, 0)),
    ("RightArm", "RightShoulder", (-13, 0, 0)),
    ("RightForeArm", "RightArm", (-27, 0, 0)),
    ("RightHand", "RightForeArm", (-24, 0, 0)),
    ("LeftUpLeg", "Hips", (9, -5, 0)),
    ("LeftLeg", "LeftUpLeg", (0, -42, 0)),
    ("LeftFoot", "LeftLeg", (0, -41, 0)),
    ("LeftToeBase", "LeftFoot", (0, -6, 13)),
    ("RightUpLeg", "Hips", (-9, -5, 0)),
    ("RightLeg", "RightUpLeg", (0, -42, 0)),
    ("RightFoot", "RightLeg", (0, -41, 0)),
    ("RightToeBase", "RightFoot", (0, -6, 13)),
    ("Jaw", "Head", (0, -3, 8)),
]
ENDS = {"Head": (0, 15, 0), "LeftHand": (18, 0, 0), "RightHand": (-18, 0, 0), "LeftToeBase": (0, 0, 6),
        "RightToeBase": (0, 0, 6), "Jaw": (0, 0, 5)}


def main() -> None:
    names = [j[0] for j in JOINTS]
    parents = [-1 if p is None else names.index(p) for _, p, _ in JOINTS]
    offsets = np.array([o for *_, o in JOINTS], float)
    rot = ("Zrotation", "Xrotation", "Yrotation")
    channels = [("Xposition", "Yposition", "Zposition") + rot if p is None else rot for _, p, _ in JOINTS]
    ends = [names.index(n) for n in ENDS]
    sk = Skeleton(tuple(names), parents, offsets, tuple(channels), ends, list(ENDS.values()), "cm", "y")

    fps, seconds, cadence = 60, 4.0, 0.9  # strides per second
    t = np.arange(int(fps * seconds) + 1) / fps
    ph = 2 * np.pi * cadence * t
    z_x_y = np.zeros((t.size, len(names), 3))  # degrees for Z, X, Y channels

    def set_(name, z=0.0, x=0.0, y=0.0):
        z_x_y[:, names.index(name)] = np.stack(np.broadcast_arrays(z, x, y), -1)

    for side, s in (("Left", 1.0), ("Right", -1.0)):
        p = ph if s > 0 else ph + np.pi
        set_(f"{side}UpLeg", z=s * 2 * np.sin(p), x=-25 * np.sin(p))  # flexion forward is -X about +Z facing
        set_(f"{side}Leg", x=30 * (1 - np.cos(p + 0.6)) * 0.5 + 5)
        set_(f"{side}Foot", x=-10 * np.sin(p + 1.2))
        set_(f"{side}Arm", z=s * -70.0, x=20 * np.sin(p + np.pi))
        set_(f"{side}ForeArm", y=s * -10 - s * 10 * (1 + np.sin(p + np.pi)))
    set_("Spine", y=4 * np.sin(ph), x=3.0)
    set_("Chest", y=-6 * np.sin(ph))
    set_("Head", x=-3 + 2 * np.sin(2 * ph))
    set_("Hips", z=3 * np.sin(ph), y=-5 * np.sin(ph))
    q = quat_from_euler(z_x_y, "ZXY", degrees=True)
    root = np.stack([2.5 * np.sin(ph), 95 + 1.5 * np.cos(2 * ph), 120 * t], -1)[:, None]
    motion = Motion(sk, q, root, 1 / fps)
    out = Path(__file__).with_name("walk.bvh")
    write_bvh(motion, out, units="cm", up="y", precision=4)
    print(f"wrote {out} ({motion.n_frames} frames)")


if __name__ == "__main__":
    main()

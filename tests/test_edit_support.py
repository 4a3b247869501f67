"""Shared helpers for the edit tests (no tests here): a small symmetric humanoid and smooth random motions
on it, the real takes, and angle comparisons."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_bvh_files

from mocap.motion import Motion
from mocap.rotations import quat_angle, quat_from_euler
from mocap.skeleton import Skeleton

SIX = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
THREE = ("Zrotation", "Xrotation", "Yrotation")

# name, parent, offset (metres, Z-up, T-pose: x is the character's left-right axis)
_JOINTS = [
    ("Hips", -1, (0.0, 0.0, 0.0)),
    ("Spine", 0, (0.0, 0.0, 0.12)),
    ("Chest", 1, (0.0, 0.01, 0.15)),
    ("Head", 2, (0.0, 0.0, 0.25)),
    ("LeftArm", 2, (0.18, 0.0, 0.12)),
    ("LeftForeArm", 4, (0.28, 0.0, 0.0)),
    ("RightArm", 2, (-0.18, 0.0, 0.12)),
    ("RightForeArm", 6, (-0.28, 0.0, 0.0)),
    ("LeftUpLeg", 0, (0.1, 0.0, -0.06)),
    ("LeftLeg", 8, (0.0, 0.01, -0.42)),
    ("RightUpLeg", 0, (-0.1, 0.0, -0.06)),
    ("RightLeg", 10, (0.0, 0.01, -0.42)),
]


def humanoid() -> Skeleton:
    names, parents, offsets = zip(*_JOINTS, strict=True)
    channels = tuple(SIX if p < 0 else THREE for p in parents)
    return Skeleton(names, parents, offsets, channels, end_parents=[3, 5, 7, 9, 11],
                    end_offsets=[(0, 0, 0.1), (0.2, 0, 0), (-0.2, 0, 0), (0, 0.1, -0.05), (0, 0.1, -0.05)])


def random_motion(seed: int, n_frames: int = 120, fps: float = 60.0, max_hz: float = 1.0,
                  amp_deg: float = 50.0, travel: float = 1.2, period: float | None = None) -> Motion:
    """Smooth random motion: each Euler angle a sum of three sinusoids up to ``max_hz`` (with ``period``:
    harmonics of 1 / period, so the pose repeats every ``period`` seconds); the root walks ``travel`` m/s
    along a gently curving path, bobbing."""
    rng = np.random.default_rng(seed)
    sk = humanoid()
    t = np.arange(n_frames) / fps
    j = sk.n_joints
    if period is None:
        freq = rng.uniform(0.1, max_hz, size=(3, 1, j, 3))
    else:
        freq = rng.integers(1, 4, size=(3, 1, j, 3)) / period
    phase = rng.uniform(0, 2 * np.pi, size=(3, 1, j, 3))
    amp = rng.uniform(0.2, 1.0, size=(3, 1, j, 3)) * amp_deg / 3
    angles = (amp * np.sin(2 * np.pi * freq * t[None, :, None, None] + phase)).sum(axis=0)
    angles[:, 0, 0] += np.degrees(rng.uniform(-0.5, 0.5) * t) + rng.uniform(-180, 180)  # heading turns
    rot = quat_from_euler(angles, "ZXY", degrees=True)
    heading = np.radians(angles[:, 0, 0])
    speed = travel * (1 + 0.2 * np.sin(2 * np.pi * 1.7 * t))
    xy = np.cumsum(np.stack([-np.sin(heading), np.cos(heading)], -1) * speed[:, None] / fps, axis=0)
    pos = np.zeros((n_frames, 1, 3))
    pos[:, 0, :2] = xy + rng.uniform(-2, 2, size=2)
    pos[:, 0, 2] = 0.9 + 0.03 * np.sin(2 * np.pi * 1.7 * t)
    return Motion(sk, rot, pos, 1.0 / fps)


def max_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Largest angle in degrees between corresponding rotations of two (..., 4) arrays."""
    return float(np.degrees(quat_angle(a, b)).max())


def real_takes():
    files = shared_bvh_files()
    if not files:
        pytest.skip("real takes ../shared/data/bvh/*.bvh are absent")
    from mocap.io.bvh import read_bvh

    return [(f.name, read_bvh(f)) for f in files]

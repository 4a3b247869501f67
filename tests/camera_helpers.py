"""Test helper: a camera pose from its position and the point it looks at (world Z-up, image y down)."""

from __future__ import annotations

import cv2
import numpy as np

from mocap.synth.rig import look_at


def look_at_pose(eye, target=(0.0, 0.0, 1.0)):
    """(rvec, tvec) world -> camera of a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, float)
    rvec = look_at(eye, np.asarray(target, float))
    R = cv2.Rodrigues(rvec)[0]
    return rvec, -R @ eye

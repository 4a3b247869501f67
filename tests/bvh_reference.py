"""An independent, deliberately simple BVH reader and forward kinematics (scipy, one joint at a time),
used only as a reference in tests. Position channels replace OFFSET; rotations are intrinsic in channel
order. Works in the file's own units and axes."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def reference_read(text: str):
    tokens = text.replace("{", " { ").replace("}", " } ").split("\n")
    names, parents, offsets, channels = [], [], [], []
    stack = []
    in_end = False
    lines = [ln.strip() for ln in tokens]
    i = 0
    while True:
        ln = lines[i]
        i += 1
        if ln.upper().startswith("MOTION"):
            break
        w = ln.split()
        if not w:
            continue
        kw = w[0].upper()
        if kw in ("ROOT", "JOINT"):
            names.append(ln.split(None, 1)[1].strip())
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append([])
            stack.append(len(names) - 1)
            in_end = False
        elif kw == "END":
            in_end = True
        elif kw == "OFFSET" and not in_end:
            offsets[stack[-1]] = [float(v) for v in w[1:4]]
        elif kw == "CHANNELS":
            channels[stack[-1]] = w[2:]
        elif kw == "}":
            if in_end:
                in_end = False
            else:
                stack.pop()
    frames = int(lines[i].split(":")[1])
    frame_time = float(lines[i + 1].split(":")[1])
    values = np.array(" ".join(lines[i + 2:]).split(), dtype=float).reshape(frames, -1)
    return names, parents, np.array(offsets), channels, frame_time, values


def reference_fk(names, parents, offsets, channels, values):
    """(F, J, 3) world positions and (F, J, 3, 3) world rotation matrices."""
    F = values.shape[0]
    J = len(names)
    pos = np.zeros((F, J, 3))
    mats = np.zeros((F, J, 3, 3))
    col = 0
    for j in range(J):
        local = np.broadcast_to(offsets[j], (F, 3)).copy()
        R = np.broadcast_to(np.eye(3), (F, 3, 3)).copy()
        for c in channels[j]:
            v = values[:, col]
            col += 1
            axis = "xyz".index(c[0].lower())
            if c.lower().endswith("position"):
                local[:, axis] = v
            else:
                R = R @ Rotation.from_euler(c[0].upper(), v[:, None], degrees=True).as_matrix()
        p = parents[j]
        if p < 0:
            mats[:, j] = R
            pos[:, j] = local
        else:
            mats[:, j] = mats[:, p] @ R
            pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", mats[:, p], local)
    return pos, mats

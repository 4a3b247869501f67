"""Rotations: unit quaternions, rotation vectors, Euler angles, interpolation, time continuity and rigid
(Kabsch / Umeyama) fits of point sets (``mocap.rotations.rigid``).

Conventions (all modules): quaternions are unit, scalar first (w, x, y, z), in the last axis of
shape (..., 4); Hamilton product; active rotations v' = q v q*. Matrices (..., 3, 3) act on column
vectors. Rotation vectors (..., 3) are axis * angle. Angles are in radians unless ``degrees=True``.
Euler sequences follow scipy (upper case intrinsic, lower case extrinsic); BVH channel order is
intrinsic (see ``mocap.rotations.euler``).

Every function broadcasts over leading dimensions and takes numpy or jax arrays (also under
``jax.jit`` / ``jax.vmap`` / ``jax.grad``); only numpy is imported at import time.
"""

from mocap.rotations.continuity import euler_continuous, quat_continuous, quat_to_euler_continuous
from mocap.rotations.euler import euler_to_matrix, matrix_to_euler, quat_from_euler, quat_to_euler
from mocap.rotations.interpolation import quat_slerp
from mocap.rotations.quaternion import (
    quat_angle,
    quat_apply,
    quat_canonical,
    quat_conj,
    quat_from_axis_angle,
    quat_from_matrix,
    quat_from_xyzw,
    quat_identity,
    quat_inv,
    quat_mul,
    quat_normalize,
    quat_to_matrix,
    quat_to_xyzw,
)
from mocap.rotations.rigid import rigid_fit, svd_rotation
from mocap.rotations.rotvec import quat_exp, quat_from_rotvec, quat_log, quat_to_axis_angle, quat_to_rotvec

__all__ = [
    "quat_identity",
    "quat_mul",
    "quat_conj",
    "quat_inv",
    "quat_normalize",
    "quat_apply",
    "quat_to_matrix",
    "quat_from_matrix",
    "quat_from_xyzw",
    "quat_to_xyzw",
    "quat_canonical",
    "quat_angle",
    "quat_from_axis_angle",
    "quat_from_rotvec",
    "quat_to_rotvec",
    "quat_exp",
    "quat_log",
    "quat_to_axis_angle",
    "quat_from_euler",
    "quat_to_euler",
    "euler_to_matrix",
    "matrix_to_euler",
    "quat_slerp",
    "quat_continuous",
    "euler_continuous",
    "quat_to_euler_continuous",
    "rigid_fit",
    "svd_rotation",
]

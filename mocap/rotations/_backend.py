"""Array-namespace selection and small numerically safe helpers shared by the rotations package.

Every public function of ``mocap.rotations`` is written once against an array namespace ``xp``:
``jax.numpy`` when any input is a ``jax.Array`` (tracers inside ``jax.jit`` / ``jax.vmap`` /
``jax.grad`` included), ``numpy`` otherwise. jax is never imported here: we only look at
``sys.modules``, so numpy-only callers never pay for importing jax.
"""

from __future__ import annotations

import sys

import numpy as np

__all__ = ["namespace", "asarray", "is_jax", "safe_norm", "wrap_angle", "cummax"]


def namespace(*arrays):
    """``jax.numpy`` if any of ``arrays`` is a ``jax.Array`` (tracers included), else ``numpy``."""
    jax = sys.modules.get("jax")
    if jax is not None:
        array_type = getattr(jax, "Array", None)
        if array_type is not None:
            for a in arrays:
                if isinstance(a, array_type):
                    import jax.numpy as jnp

                    return jnp
    return np


def is_jax(xp) -> bool:
    """True when ``xp`` is ``jax.numpy``."""
    return xp is not np


def asarray(x, xp):
    """``x`` as a floating array of namespace ``xp`` (float64 unless it already is floating)."""
    if xp is np:
        x = np.asarray(x)
        if not np.issubdtype(x.dtype, np.floating):
            x = x.astype(np.float64)
        return x
    x = xp.asarray(x)
    if not xp.issubdtype(x.dtype, xp.floating):
        x = x.astype(float)  # float64 with jax_enable_x64, float32 otherwise
    return x


def safe_norm(v, xp, axis=-1, keepdims=False):
    """Euclidean norm along ``axis`` whose gradient is finite (zero) at ``v == 0`` ("double where")."""
    n2 = xp.sum(v * v, axis=axis, keepdims=keepdims)
    pos = n2 > 0
    return xp.where(pos, xp.sqrt(xp.where(pos, n2, 1.0)), 0.0)


def wrap_angle(x, xp, half=np.pi):
    """``x`` wrapped into [-half, half] (``half`` = pi for radians, 180 for degrees)."""
    full = 2 * half
    return x - full * xp.round(x / full)


def cummax(x, xp, axis=0):
    """Running maximum along ``axis`` (``np.maximum.accumulate`` / ``jax.lax.cummax``)."""
    if xp is np:
        return np.maximum.accumulate(x, axis=axis)
    import jax

    return jax.lax.cummax(x, axis=axis % x.ndim)

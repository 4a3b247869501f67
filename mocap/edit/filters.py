"""Motion signal processing: zero-phase low-pass (Butterworth), Savitzky-Golay, Gaussian and median
despiking of a motion's position channels and of its rotations.

Rotations are filtered on the rotations, not on Euler angles: per joint the quaternions are made
hemisphere-continuous, a slowly varying local mean ``m`` is taken (a triple box average of the components
over a window longer than the filter's, renormalised), each rotation is expressed as the rotation vector
``r = log(m^-1 q)``, the rotation vectors are filtered like any signal, and ``m exp(r')`` is renormalised.
(For median despiking the centre is the running median of the components, which a spike does not pull.)
Because the mean varies more slowly than the filter passes, the result has the filter's own response
(a 6 Hz Butterworth removes a 60 Hz tremor of a joint, whatever its rotation), a constant stays constant
and the output is unit length.

The per-sample work around the row filter (gather with hemisphere continuity, local mean, log map, exp map,
renormalisation, scatter back into (F, J, 4)) runs in the compiled kernels of ``mocap.edit._jit`` where
numba is available, else as the numpy code of ``mocap.edit._kernels`` (the same results to ~1e-15).
"""

from __future__ import annotations

import threading

import numpy as np

from mocap.edit import _kernels as K
from mocap.edit import signals
from mocap.edit.rigid import position_slot
from mocap.errors import UsageError
from mocap.motion import Motion

__all__ = ["FILTERS", "CHANNELS", "butterworth", "butterworth_rows", "savgol", "gaussian", "median",
           "filter_rotations", "filter_frames", "select_joints"]

FILTERS = ("butterworth", "savgol", "gaussian", "median")
CHANNELS = ("all", "rotations", "positions")
_BIG_RESIDUAL = 2.0  # radians: beyond this the mean is too far from the rotations; use a closer one


def select_joints(motion: Motion, joints) -> np.ndarray:
    """Indices of the named joints (all joints for None); UsageError naming an unknown one."""
    sk = motion.skeleton
    if joints is None:
        return np.arange(sk.n_joints)
    idx = []
    for name in joints:
        if name not in sk.names:
            raise UsageError(f"--joints: no joint named {name!r}; the joints are {', '.join(sk.names)}")
        idx.append(sk.index(name))
    return np.array(sorted(set(idx)), dtype=np.intp)


def _box3(x: np.ndarray, width: int) -> np.ndarray:
    from scipy.ndimage import uniform_filter1d

    if width <= 1:
        return x.copy()
    y = uniform_filter1d(x, width, axis=-1, mode="nearest")
    uniform_filter1d(y, width, axis=-1, mode="nearest", output=y)
    return uniform_filter1d(y, width, axis=-1, mode="nearest", output=y)


def _columns(js: np.ndarray):
    """A slice for sorted indices that are contiguous, else the indices."""
    return slice(int(js[0]), int(js[-1]) + 1) if js[-1] - js[0] + 1 == js.size else js


def filter_rotations(rot: np.ndarray, fn, mean_window: int, joints=None, robust: bool = False,
                     sink=None) -> np.ndarray | None:
    """Rotations (F, J, 4) with the row filter ``fn`` ((C, F) -> (C, F)) applied in the log space around a
    local mean over ``mean_window`` frames (see the module docstring); only ``joints`` (indices) change.
    ``robust``: the centre is the running median of the components instead (for despiking: a spike does not
    pull it). ``sink``: instead of returning the rotations, hand every chunk of joints over frames last, as
    ``sink(joint_indices, quaternions (j, 4, F))`` (possibly from two threads at once; every joint once),
    so a following stage that works frames last (the resampling spline) needs no transpose."""
    f, n_joints = rot.shape[:2]
    mean_window = min(mean_window, 2 * f + 1)  # wider than the take is its mean (a low cutoff's window)
    joints = np.arange(n_joints) if joints is None else np.asarray(joints, dtype=np.intp)
    if sink is not None:
        joints = np.arange(n_joints)
    if f < 2 or joints.size == 0:
        if sink is None:
            return rot.copy()
        sink(np.arange(n_joints), np.ascontiguousarray(rot.transpose(1, 2, 0)))
        return None
    out = np.empty_like(rot) if sink is None else None  # every column is written: filtered, or copied
    rest = np.setdiff1d(np.arange(n_joints), joints)
    if rest.size:
        out[:, rest] = rot[:, rest]

    jit = K.jit()
    local = threading.local()

    def work_jit(sl):
        # compiled kernels: gathered frames last (hemisphere-continuous) straight from the (F, J, 4) take,
        # log map, row filter, exp map scattered straight back: no transposes
        js = joints[sl]
        x = _scratch(local, "x", (js.size, 4, f))
        moving = np.empty(js.size, dtype=np.bool_)
        jit.gather_rotations(rot, js, x, moving)
        if not moving.all():  # a constant joint is left exactly as it is (nothing to flip)
            if sink is not None:
                sink(js[~moving], x[~moving])
            else:
                out[:, js[~moving]] = rot[:, js[~moving]]
            js, x = js[moving], x[moving]
        if not js.size:
            return
        m, r = _residuals_jit(jit, x, fn, mean_window, robust, local)
        if sink is not None:
            jit.exp_scatter(m, r, x.transpose(2, 0, 1), np.arange(js.size))  # into x, frames last
            sink(js, x)
        else:
            jit.exp_scatter(m, r, out, js)

    def work(sl):
        js = joints[sl]
        cols = _columns(js)
        # (j, 4, F): each joint's components as contiguous rows (one blocked 2-D transpose of (F, 4 j))
        x = K.transpose(rot[:, cols].reshape(f, -1)).reshape(js.size, 4, f)
        moving = (x != x[..., :1]).any(axis=(1, 2))
        if not moving.all():
            if sink is not None:
                sink(js[~moving], x[~moving])
            else:
                out[:, js[~moving]] = rot[:, js[~moving]]
            js, x = js[moving], x[moving]
            cols = _columns(js) if js.size else cols
        if not js.size:
            return
        q = _filter_quaternions(x, fn, mean_window, robust)  # (j, 4, F)
        if sink is not None:
            sink(js, q)
        elif isinstance(cols, slice):  # straight into the output's columns (a view of the contiguous output)
            K.transpose(q.reshape(-1, f), out.reshape(f, -1)[:, 4 * cols.start:4 * cols.stop])
        else:
            out[:, js] = K.transpose(q.reshape(-1, f)).reshape(f, js.size, 4)

    K.parallel_map(work if jit is None else work_jit, K.joint_chunks(joints.size, f))
    return out


def _scratch(local, name: str, shape: tuple) -> np.ndarray:
    """A C-contiguous work array of ``shape``, one per thread and name, reused between the chunks of one
    call (fresh arrays per chunk measured ~0.1 s of page faults per call on a 100,000-frame take)."""
    size = int(np.prod(shape))
    flat = getattr(local, name, None)
    if flat is None or flat.size < size:
        flat = np.empty(size)
        setattr(local, name, flat)
    return flat[:size].reshape(shape)


def _residuals_jit(jit, x: np.ndarray, fn, mean_window: int, robust: bool, local):
    """(m (j, 4, F), filtered rotation vectors (j, 3, F)) of hemisphere-continuous quaternions x (j, 4, F)
    by the compiled kernels: ``_filter_quaternions`` up to the exp map (``local``: the thread's scratch)."""
    nj, _, f = x.shape
    flat = x.reshape(-1, f)
    if robust:
        m = np.ascontiguousarray(signals.running_median(flat, mean_window)).reshape(nj, 4, f)
    elif mean_window > 1:
        m = _scratch(local, "m", (nj, 4, f))
        jit.box3_rows(flat, mean_window, m.reshape(-1, f))
    else:
        m = x.copy()
    r = _scratch(local, "r", (nj, 3, f))
    big = np.empty(nj)
    jit.log_rows(m, x, r, big)  # a zero centre (components cancelling) becomes the identity
    far = big > _BIG_RESIDUAL ** 2
    if far.any():  # fast spins: centre on the filtered components instead
        xf = x[far]
        mf = K.normalize(fn(xf.reshape(-1, f)).reshape(-1, 4, f).transpose(1, 0, 2))
        m[far] = mf.transpose(1, 0, 2)
        rf = np.empty((3,) + mf.shape[1:])
        K.log_residual(mf, xf.transpose(1, 0, 2), rf)
        r[far] = rf.transpose(1, 0, 2)
    return m, fn(r.reshape(3 * nj, f)).reshape(nj, 3, f)


def _filter_quaternions(x: np.ndarray, fn, mean_window: int, robust: bool) -> np.ndarray:
    """(J, 4, F) unit quaternions (contiguous) filtered in the log space around a local mean, in place."""
    nj, _, f = x.shape
    xc = x.transpose(1, 0, 2)  # (4, J, F) view: the kernels' component-major layout
    K.continuous(xc)
    flat = x.reshape(-1, f)
    centre = signals.running_median(flat, mean_window) if robust else _box3(flat, mean_window)
    # The centre need not be normalised: the log map and the renormalised output depend on its direction
    # only. A zero centre (components cancelling over the window) is replaced by the identity.
    m = centre.reshape(nj, 4, f).transpose(1, 0, 2)
    zero = np.einsum("cjf,cjf->jf", m, m) == 0
    if zero.any():
        m[:, zero] = np.array([1.0, 0.0, 0.0, 0.0])[:, None]
    r = np.empty((nj, 3, f))  # rows (j, component) contiguous for the row filter
    rv = r.transpose(1, 0, 2)
    K.log_residual(m, xc, rv)
    far = np.einsum("cjf,cjf->jf", rv, rv).max(axis=-1) > _BIG_RESIDUAL ** 2
    if far.any():  # fast spins: centre on the filtered components instead
        mf = K.normalize(fn(x[far].reshape(-1, f)).reshape(-1, 4, f).transpose(1, 0, 2))
        m[:, far] = mf
        rf = np.empty((3,) + mf.shape[1:])
        K.log_residual(mf, xc[:, far], rf)
        rv[:, far] = rf
    rf = fn(r.reshape(3 * nj, f)).reshape(nj, 3, f).transpose(1, 0, 2)
    K.apply_residual(m, rf, xc, unit=True)  # x is no longer needed: the output goes in its place
    return x


def filter_frames(x: np.ndarray, fn, cols=None, sink=None) -> np.ndarray | None:
    """Copy of frames x (F, C) with the row filter ``fn`` applied to the columns ``cols`` (default all)
    along the frames; a constant column is left exactly as it is. Column chunks, up to two threads.
    ``sink``: instead of returning the frames, hand every chunk of columns over frames last, as
    ``sink(column_indices, rows (c, F))`` (every column once; ``cols`` must then be all of them)."""
    f = x.shape[0]
    cols = np.arange(x.shape[1]) if cols is None else np.asarray(cols, dtype=np.intp)
    if sink is not None and cols.size != x.shape[1]:
        raise ValueError("filter_frames: a sink takes every column")
    if not cols.size or f < 2:
        if sink is None:
            return x.copy()
        if cols.size:
            sink(cols, np.ascontiguousarray(x.T))
        return None
    out = np.empty_like(x) if sink is None else None  # every column is written: filtered, or copied
    rest = np.setdiff1d(np.arange(x.shape[1]), cols)
    if rest.size:
        out[:, rest] = x[:, rest]

    def work(sl):
        cs = cols[sl]
        c = _columns(cs)
        xt = K.transpose(x[:, c])  # (C, F)
        moving = (xt != xt[:, :1]).any(axis=-1)
        if not moving.all():
            if sink is not None:
                sink(cs[~moving], xt[~moving])
            else:
                out[:, cs[~moving]] = x[:, cs[~moving]]
            cs, xt = cs[moving], xt[moving]
            c = _columns(cs) if cs.size else c
        if not cs.size:
            return
        if sink is not None:
            sink(cs, fn(xt))
        elif isinstance(c, slice):
            K.transpose(fn(xt), out[:, c])
        else:
            out[:, cs] = fn(xt).T

    K.parallel_map(work, K.joint_chunks(cols.size, f, per_joint=1))
    return out


def _filter_positions(motion: Motion, fn, joints: np.ndarray) -> np.ndarray:
    slots = np.array([k for k in (position_slot(motion, int(j)) for j in joints) if k is not None], np.intp)
    f = motion.n_frames
    if not slots.size:
        return motion.positions.copy()
    cols = (3 * slots[:, None] + np.arange(3)).reshape(-1)
    return filter_frames(motion.positions.reshape(f, -1), fn, cols).reshape(motion.positions.shape)


def _apply(motion: Motion, fn, mean_window: int, joints, channels: str, robust: bool = False) -> Motion:
    if channels not in CHANNELS:
        raise UsageError(f"--channels must be one of {', '.join(CHANNELS)}, not {channels!r}")
    idx = select_joints(motion, joints)
    rot, pos = motion.rotations, motion.positions
    if channels in ("all", "rotations"):
        rot = filter_rotations(rot, fn, mean_window, idx, robust)
    if channels in ("all", "positions"):
        pos = _filter_positions(motion, fn, idx)
    return motion.replace(rotations=rot, positions=pos)


def butterworth_rows(fps: float, cutoff: float, order: int):
    """(row filter, mean window) of ``butterworth``: the filter of (C, F) rows and the frames of the local
    mean of the rotations (checked cutoff and order)."""
    cutoff = signals.check_cutoff(cutoff, fps)
    order = signals.check_order(order)
    return (lambda x: signals.butterworth(x, fps, cutoff, order)), max(1, int(round(2.0 * fps / cutoff)))


def butterworth(motion: Motion, cutoff: float, order: int = 4, joints=None, channels: str = "all") -> Motion:
    """Zero-phase Butterworth low-pass at ``cutoff`` Hz (below the Nyquist frequency, fps / 2) of the given
    ``order`` (1..8; run forward and backward, so twice the roll-off)."""
    fn, mean_window = butterworth_rows(motion.fps, cutoff, order)
    return _apply(motion, fn, mean_window, joints, channels)


def savgol(motion: Motion, window: int, polyorder: int = 3, joints=None, channels: str = "all") -> Motion:
    """Savitzky-Golay smoothing over ``window`` frames (odd, more than ``polyorder``, at most the frames)."""
    if (isinstance(polyorder, bool) or not isinstance(polyorder, (int, np.integer))
            or not 0 <= polyorder <= 10):
        raise UsageError(f"--polyorder must be a whole number from 0 to 10, got {polyorder!r}")
    window = signals.check_window(window, minimum=signals.savgol_min_window(polyorder),
                                  n_frames=motion.n_frames)
    return _apply(motion, lambda x: signals.savgol(x, window, polyorder), window, joints, channels)


def gaussian(motion: Motion, sigma: float, joints=None, channels: str = "all") -> Motion:
    """Gaussian smoothing, standard deviation ``sigma`` frames (> 0)."""
    sigma = signals.check_sigma(sigma)
    return _apply(motion, lambda x: signals.gaussian(x, sigma), int(round(4 * sigma)) + 1, joints, channels)


def median(motion: Motion, window: int = 5, threshold: float = 3.0, joints=None,
           channels: str = "all") -> Motion:
    """Median despiking over ``window`` frames (odd, >= 3): samples more than ``threshold`` robust standard
    deviations from the running median are replaced by it (``threshold = 0``: plain median filter)."""
    window = signals.check_window(window, n_frames=motion.n_frames if motion.n_frames >= 3 else None)
    try:
        threshold = float(threshold)
    except (TypeError, ValueError):
        threshold = float("nan")
    if not (np.isfinite(threshold) and threshold >= 0):
        raise UsageError(f"--threshold must be a number >= 0 (robust standard deviations; 0: plain median), "
                         f"got {threshold!r}")
    return _apply(motion, lambda x: signals.despike(x, window, threshold), window, joints, channels,
                  robust=True)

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
"""

from __future__ import annotations

import numpy as np

from mocap.edit import _kernels as K
from mocap.edit import signals
from mocap.edit.rigid import position_slot
from mocap.errors import UsageError
from mocap.motion import Motion

__all__ = ["FILTERS", "CHANNELS", "butterworth", "savgol", "gaussian", "median", "filter_rotations",
           "filter_frames", "select_joints"]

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
    y = uniform_filter1d(y, width, axis=-1, mode="nearest")
    return uniform_filter1d(y, width, axis=-1, mode="nearest")


def filter_rotations(rot: np.ndarray, fn, mean_window: int, joints=None, robust: bool = False) -> np.ndarray:
    """Rotations (F, J, 4) with the row filter ``fn`` ((C, F) -> (C, F)) applied in the log space around a
    local mean over ``mean_window`` frames (see the module docstring); only ``joints`` (indices) change.
    ``robust``: the centre is the running median of the components instead (for despiking: a spike does not
    pull it)."""
    f, n_joints = rot.shape[:2]
    joints = np.arange(n_joints) if joints is None else np.asarray(joints, dtype=np.intp)
    if f < 2 or joints.size == 0:
        return rot.copy()
    out = np.empty_like(rot)  # every column is written: filtered, or copied if unchanged
    rest = np.setdiff1d(np.arange(n_joints), joints)
    out[:, rest] = rot[:, rest]
    contiguous = np.array_equal(joints, np.arange(joints[0], joints[-1] + 1))

    def work(sl):
        js = joints[sl]
        cols = slice(js[0], js[-1] + 1) if contiguous else js
        x = K.continuous(K.to_component_major(rot, cols))  # (4, j, F)
        moving = (x != x[..., :1]).any(axis=(0, 2))
        if not moving.all():
            out[:, js[~moving]] = rot[:, js[~moving]]
            js, x = js[moving], x[:, moving]
        if js.size:
            q = _filter_quaternions(x, fn, mean_window, robust)
            if contiguous and js.size == js[-1] - js[0] + 1:
                K.frames_first(out[:, js[0]:js[-1] + 1], q)
            else:
                out[:, js] = q.transpose(2, 1, 0)

    K.parallel_map(work, K.joint_chunks(joints.size, f))
    return out


def _filter_quaternions(x: np.ndarray, fn, mean_window: int, robust: bool) -> np.ndarray:
    """(4, J, F) hemisphere-continuous unit quaternions filtered in the log space around a local mean."""
    _, nj, f = x.shape
    centre = signals.running_median(x, mean_window) if robust else _box3(x, mean_window)
    m = K.normalize(centre)
    r = K.log_residual(m.reshape(4, -1), x.reshape(4, -1)).reshape(3, nj, f)
    far = np.einsum("cjf,cjf->jf", r, r).max(axis=-1) > _BIG_RESIDUAL ** 2
    if far.any():  # fast spins: centre on the filtered components instead
        m[:, far] = K.normalize(fn(x[:, far].reshape(-1, f)).reshape(4, -1, f))
        r[:, far] = K.log_residual(m[:, far].reshape(4, -1), x[:, far].reshape(4, -1)).reshape(3, -1, f)
    rf = fn(r.reshape(3 * nj, f)).reshape(3, -1)
    return K.normalize(K.apply_residual(m.reshape(4, -1), rf)).reshape(4, nj, f)


def filter_frames(x: np.ndarray, fn, cols=None) -> np.ndarray:
    """Copy of frames x (F, C) with the row filter ``fn`` applied to the columns ``cols`` (default all)
    along the frames; a constant column is left exactly as it is. Joint chunks, up to two threads."""
    f = x.shape[0]
    cols = np.arange(x.shape[1]) if cols is None else np.asarray(cols, dtype=np.intp)
    if not cols.size or f < 2:
        return x.copy()
    out = np.empty_like(x)  # every column is written: filtered, or copied if unchanged
    rest = np.setdiff1d(np.arange(x.shape[1]), cols)
    if rest.size:
        out[:, rest] = x[:, rest]
    dense = np.array_equal(cols, np.arange(cols[0], cols[-1] + 1))

    def work(sl):
        c = slice(cols[sl][0], cols[sl][-1] + 1) if dense else cols[sl]
        src = x[:, c]
        xt = K.frames_last(np.empty(src.shape[::-1]), src)  # (C, F)
        moving = (xt != xt[:, :1]).any(axis=-1)
        if moving.all():
            if dense:
                K.frames_first(out[:, c], fn(xt))
            else:
                out[:, c] = fn(xt).T
        else:
            still = cols[sl][~moving]
            out[:, still] = x[:, still]
            if moving.any():
                out[:, cols[sl][moving]] = fn(xt[moving]).T

    K.parallel_map(work, K.joint_chunks(cols.size, f))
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


def butterworth(motion: Motion, cutoff: float, order: int = 4, joints=None, channels: str = "all") -> Motion:
    """Zero-phase Butterworth low-pass at ``cutoff`` Hz (below the Nyquist frequency, fps / 2) of the given
    ``order`` (1..8; run forward and backward, so twice the roll-off)."""
    fps = motion.fps
    cutoff = signals.check_cutoff(cutoff, fps)
    order = signals.check_order(order)
    return _apply(motion, lambda x: signals.butterworth(x, fps, cutoff, order),
                  max(1, int(round(2.0 * fps / cutoff))), joints, channels)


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
    sigma = signals.check_positive(sigma, "--sigma", "a positive number of frames (or seconds, '0.02s')")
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

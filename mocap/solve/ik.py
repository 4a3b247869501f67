"""Batched Levenberg-Marquardt inverse kinematics in JAX (float64), with the analytic geometric Jacobian.

Per frame, weighted nonlinear least squares over the skeleton's free parameters:

- a joint with three rotation channels: a world-frame rotation-vector increment delta (three
  parameters) around the current estimate, applied as ``R_j_world <- exp(delta) R_j_world``; no pose
  is singular. The derivative of a marker x below joint j (position p_j) is ``-[x - p_j]_x``;
- a joint with one or two rotation channels keeps its BVH layout: the first of two axes turns in the
  parent's frame (``R <- R(d a, first) R``), the last one in the joint's own frame
  (``R <- R R(d b, last)``), so ``R = R(a, first) R(b, last)`` stays on its manifold;
  the derivative is ``axis_world x (x - p_j)``;
- position channels: the local position along each listed axis; derivative ``R_parent e_axis``.

Residuals: every visible marker (weights from the marker set; NaN = missing, weight 0), with a Cauchy
robust loss (IRLS weights ``1 / (1 + |r|^2 / c^2)``) so a marker that jumps does not drag the segment;
a weak prior on every non-root joint's rotation (splits an unobservable twist evenly between joints,
e.g. two spine joints of which one carries no marker); optional soft joint limits (a penalty on the
anatomical angles outside their range) and an optional temporal prior (towards a smoothed pose).

Speed: the normal equations (D x D, D the number of parameters) are formed in closed form from per-joint
subtree moments of the markers (no Jacobian matrix is built; every static placement is a gather or a mask,
never a scatter) and solved per frame by Cholesky; frames are batched with ``vmap`` in chunks of fixed
size, several chunks per call (one compiled solver per model topology and chunk shape, cached by ``jax``'s
persistent compilation cache across runs; every setting is a runtime argument, so changing one does not
recompile). Each chunk runs up to a given number of iterations in a while loop that stops when every
frame of the chunk has converged; the driver (`solve_frames`) re-runs only the frames that have not
converged, so a take costs what its typical frame needs, not what its slowest frame needs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from mocap.skeleton import ROTATION_CHANNELS, Skeleton

__all__ = ["IKModel", "IKOptions", "IKResult", "JointLimits", "build_model", "solve_frames",
           "marker_positions"]

KIND_WORLD, KIND_PARENT, KIND_OWN, KIND_TRANS, KIND_NONE = 0, 1, 2, 3, 4
_FILE_TO_LIBRARY = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 0.0, 1.0), "Z": (0.0, -1.0, 0.0)}
_SAME = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Soft limits on each joint's anatomical angles: its local rotation is the intrinsic Euler product
    of ``signs[j, k] * angle_k`` about ``orders[j][k]`` (library axes); ``lower`` / ``upper`` (J, 3) radians.
    A joint whose bounds are all +-inf (or that is absent from ``limited``) is not limited."""

    orders: tuple[str, ...]
    signs: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        for name in ("signs", "lower", "upper"):
            a = np.array(getattr(self, name), dtype=np.float64).reshape(-1, 3)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if not (len(self.orders) == self.signs.shape[0] == self.lower.shape[0] == self.upper.shape[0]):
            raise ValueError("joint limits: orders, signs, lower and upper disagree in length")
        for o in self.orders:
            if sorted(o.upper()) != ["X", "Y", "Z"]:
                raise ValueError(f"joint limits: order {o!r} is not a permutation of XYZ")


@dataclass(frozen=True)
class IKOptions:
    """Solver settings (lengths in metres, angles in radians).

    robust_scale: Cauchy scale c of the marker residuals (inf: plain least squares).
    rest_prior: weight (m / rad) of the prior pulling each non-root joint's rotation to the rest pose.
    limit_weight: weight (m / rad) of the soft joint-limit penalty (used when limits are given).
    smooth_weight / smooth_translation_weight: weights (m / rad, dimensionless) of the temporal prior
    towards the reference pose (`solve_frames`' ``reference``), 0 when none.
    first_iterations: iterations every frame gets; then frames that have not converged get
    ``more_iterations`` at a time, up to ``max_iterations`` in all (3 then 2: most frames converge in
    2 or 3, and a chunk runs as long as its slowest frame).
    move_tol: converged when an accepted step moves the markers by less than this (m, RMS over the
    weighted markers, from the linearisation; 0.1 mm, a tenth of typical marker noise: the next step
    would move them by micrometres. With 1e-5 most frames took a third iteration to find that out, for
    joint positions within 1 um of these);
    x_tol: or when its largest component is below this (rad or m).
    initial_lambda: the Marquardt damping of the first step, relative to diag(H). Small (1e-6): the
    start (segment frames) is close, and with 1e-3 the damping, larger than H's smallest eigenvalues
    (a twist that few markers see, the split of a rotation between neighbouring joints), slowed those
    directions down: 5.5 iterations per frame instead of 3.2, for the same solution. A far start (the
    rest pose) wants 1e-3: a rejected step costs an iteration.
    chunk: frames per compiled batch; small_chunk the batch of the frames that need more iterations;
    chunks_per_call: batches run one after the other in one call of the compiled solver.
    16 to 64 frames run equally fast on CPU (128 about 20 % slower, 512 much slower: the working set
    leaves the cache), and with both 32 a take compiles one shape only.
    """

    robust_scale: float = 0.03
    rest_prior: float = 3e-3
    limit_weight: float = 0.1
    smooth_weight: float = 0.0
    smooth_translation_weight: float = 0.0
    first_iterations: int = 3
    more_iterations: int = 2
    max_iterations: int = 60
    move_tol: float = 1e-4
    x_tol: float = 1e-8
    chunk: int = 32
    small_chunk: int = 32
    chunks_per_call: int = 8
    initial_lambda: float = 1e-6


@dataclass(frozen=True, eq=False)
class IKModel:
    """Static description of one skeleton + marker set problem (numpy arrays; hashed by identity).

    marker_joints (M,), marker_offsets (M, 3) metres in the joint frame, marker_weights (M,);
    dof_joint / dof_kind / dof_slot (D,), dof_axis (D, 3); subtree (M, D): 1 where the parameter moves
    the marker; limits or None."""

    skeleton: Skeleton
    marker_joints: np.ndarray
    marker_offsets: np.ndarray
    marker_weights: np.ndarray
    dof_joint: np.ndarray
    dof_kind: np.ndarray
    dof_slot: np.ndarray
    dof_axis: np.ndarray
    subtree: np.ndarray
    limits: JointLimits | None = None
    key: tuple = field(default=())
    trajectory_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    @property
    def n_dofs(self) -> int:
        return int(self.dof_joint.size)

    @property
    def n_markers(self) -> int:
        return int(self.marker_joints.size)


def channel_axes(skeleton: Skeleton, j: int) -> np.ndarray:
    """(K, 3) unit axes (library frame) of joint j's rotation channels in file order. The channel layout
    applies in the BVH file's frame: for a Z-up skeleton that is its Y-up file (file X, Y, Z are library
    X, Z, -Y); for a Y-up skeleton the axes are the named ones."""
    table = _FILE_TO_LIBRARY if skeleton.up == "z" else _SAME
    return np.array([table[c[0]] for c in skeleton.channels[j] if c in ROTATION_CHANNELS],
                    dtype=np.float64).reshape(-1, 3)


def _ancestors(parents: np.ndarray) -> np.ndarray:
    """(J, J) bool: a[i, j] is True where j is i or an ancestor of i."""
    n = parents.size
    a = np.eye(n, dtype=bool)
    for i in range(n):
        if parents[i] >= 0:
            a[i] |= a[parents[i]]
    return a


def build_model(skeleton: Skeleton, marker_joints, marker_offsets, marker_weights=None,
                limits: JointLimits | None = None) -> IKModel:
    """The IK problem for ``skeleton`` (metres) and markers on joints ``marker_joints`` (M,) at
    ``marker_offsets`` (M, 3). A joint whose subtree carries no marker gets no parameter (it keeps its
    initial rotation); so does a marker-less joint whose every child has position channels (a trajectory
    node: the children's own channels already give the freedom). Position channels are parameters at a
    root or under a trajectory node only; elsewhere they keep their initial values (the bone)."""
    mj = np.asarray(marker_joints, np.int64).reshape(-1)
    off = np.asarray(marker_offsets, np.float64).reshape(-1, 3)
    w = np.ones(mj.size) if marker_weights is None else np.asarray(marker_weights, np.float64).reshape(-1)
    par = skeleton.parents
    anc = _ancestors(par)  # anc[i, j]: j is i or above i
    moves = anc[mj]  # (M, J): joint j moves marker m
    has_markers_below = moves.any(axis=0)
    own = np.zeros(skeleton.n_joints, bool)
    own[mj] = True
    children = [np.flatnonzero(par == j) for j in range(skeleton.n_joints)]
    pos_index = {int(j): i for i, j in enumerate(skeleton.position_joints)}
    dj, dk, ds, da = [], [], [], []
    node = np.zeros(skeleton.n_joints, bool)  # trajectory nodes: frozen, their children move freely
    for j in range(skeleton.n_joints):
        if not has_markers_below[j]:
            continue
        kids = children[j]
        if not own[j] and kids.size and all(len(skeleton.position_axes(int(c))) == 3 for c in kids):
            node[j] = True
            continue
        axes = list(channel_axes(skeleton, j))
        if len(axes) == 3:
            kinds = [KIND_WORLD] * 3
            axes = list(np.eye(3))
        elif len(axes) == 2:
            kinds = [KIND_PARENT, KIND_OWN]
        else:
            kinds = [KIND_OWN] * len(axes)
        for s, (k, a) in enumerate(zip(kinds, axes, strict=True)):
            dj.append(j)
            dk.append(k)
            ds.append(s)
            da.append(a)
        # Position channels are free at a root (or under a trajectory node) only; elsewhere they hold the
        # bone (files that give every joint position channels, constant at the offsets).
        free_position = par[j] < 0 or node[par[j]]
        for c in skeleton.position_axes(j) if free_position else ():
            dj.append(j)
            dk.append(KIND_TRANS)
            ds.append(pos_index[j] * 3 + c)
            da.append(np.eye(3)[c])
    dj = np.array(dj, np.int64)
    subtree = moves[:, dj].astype(np.float64) if dj.size else np.zeros((mj.size, 0))
    # The compiled solver depends on the topology only (lengths, offsets and weights are its arguments).
    key = (skeleton.up, par.tobytes(), tuple(skeleton.channels), mj.tobytes(), None if limits is None else
           (limits.orders, limits.signs.tobytes(), limits.lower.tobytes(), limits.upper.tobytes()))
    return IKModel(skeleton, mj, off, w, dj, np.array(dk, np.int64), np.array(ds, np.int64),
                   np.array(da, np.float64).reshape(-1, 3), subtree, limits, key, node)


def marker_positions(skeleton: Skeleton, marker_joints, marker_offsets, rotations, positions) -> np.ndarray:
    """(F, M, 3) world marker positions (numpy) of a motion given as local rotations and positions."""
    from mocap.kinematics import forward_kinematics
    from mocap.rotations import quat_apply

    wq, wp = forward_kinematics(skeleton, rotations, positions)
    return wp[:, marker_joints] + quat_apply(wq[:, marker_joints], np.asarray(marker_offsets))


# ------------------------------------------------------------------------------------------- the kernel


def kernel_weights(opts: IKOptions, smooth: bool = True) -> np.ndarray:
    """The kernel's runtime settings (geom[2]): smooth_weight, smooth_translation_weight (0 without
    ``smooth``), robust c^2 (1e20 for an infinite scale: plain least squares to 1e-20 relative),
    rest_prior, limit_weight, move_tol, x_tol."""
    c = float(opts.robust_scale)
    return np.array([opts.smooth_weight if smooth else 0.0, opts.smooth_translation_weight if smooth else 0.0,
                     c * c if np.isfinite(c) else 1e20, opts.rest_prior, opts.limit_weight, opts.move_tol,
                     opts.x_tol], np.float64)


def _kernel(model: IKModel, use_smooth: bool):
    """The per-chunk solver: f(q (B,J,4), t (B,P,3), obs (B,M,3), w (B,M), qref, tref, n_iter, lam, geom)."""
    return _build(model, None, use_smooth)["jit"]


def _build(model: IKModel, opts: IKOptions | None, use_smooth: bool) -> dict:
    """The kernel's pieces (single-frame functions) and the jitted batched solver. ``opts`` is unused
    (kept for the callers' convenience): every setting is a runtime argument (`kernel_weights`)."""
    from mocap._jax import configure_jax

    jax = configure_jax()
    import jax.numpy as jnp

    from mocap.kinematics import _plan
    from mocap.rotations import quat_from_rotvec, quat_to_euler, quat_to_rotvec

    # Lean quaternion and vector products for the kernel: the same arithmetic as mocap.rotations' in
    # about half the traced operations (whole-vector slices and one concatenate instead of a slice and
    # squeeze per component and a stack), which is what tracing the solver costs.
    def _roll(x):
        return jnp.concatenate([x[..., 1:], x[..., :1]], axis=-1)

    def cross(a, b):  # (a x b)_i = a_{i+1} b_{i+2} - a_{i+2} b_{i+1}
        return _roll(a * _roll(b) - _roll(a) * b)

    def quat_mul(a, b):
        aw, av, bw, bv = a[..., :1], a[..., 1:], b[..., :1], b[..., 1:]
        return jnp.concatenate([aw * bw - jnp.sum(av * bv, axis=-1, keepdims=True),
                                aw * bv + bw * av + cross(av, bv)], axis=-1)

    def quat_conj(q):
        return q * np.array([1.0, -1.0, -1.0, -1.0])

    def quat_apply(q, v):
        w, u = q[..., :1], q[..., 1:]
        t2 = 2.0 * cross(u, v)
        return v + w * t2 + cross(u, t2)

    sk = model.skeleton
    J, D = sk.n_joints, model.n_dofs
    P = len(sk.position_joints)
    mj = np.asarray(model.marker_joints)
    # Lengths are arguments, not constants: one compiled solver serves every skeleton of the same
    # topology (a calibrated one, another subject). FK (mocap.kinematics' recursion, one depth level at
    # a time) takes each joint's local position from the rest offsets or its position channels' values.
    fk_levels = _plan(sk).levels
    fk_inverse = _plan(sk).inverse
    local_index = np.arange(J)
    local_index[sk.position_joints] = J + np.arange(P)  # into concat(offsets, positions)
    dof_joint = np.asarray(model.dof_joint)
    kind = model.dof_kind
    axis = np.asarray(model.dof_axis)
    parent_or_self = np.where(sk.parents >= 0, sk.parents, J)  # J: the identity (world) for roots
    dof_parent = np.asarray(parent_or_self[model.dof_joint])
    k_world = np.asarray(kind == KIND_WORLD)
    k_own = np.asarray(kind == KIND_OWN)
    # The settings are runtime arguments (geom[2], see `kernel_weights`), not constants: changing one does
    # not recompile. Infinite robust_scale (plain least squares) is c^2 = 1e20 there.
    del opts

    # Per-joint slots (3 rotation slots each) for the update and the per-joint priors.
    rot = kind != KIND_TRANS
    slot_kind = np.full((J, 3), KIND_NONE, np.int64)
    slot_axis = np.zeros((J, 3, 3))
    slot_dof = np.full((J, 3), D, np.int64)  # D: a dummy column
    slot_kind[model.dof_joint[rot], model.dof_slot[rot]] = kind[rot]
    slot_axis[model.dof_joint[rot], model.dof_slot[rot]] = model.dof_axis[rot]
    slot_dof[model.dof_joint[rot], model.dof_slot[rot]] = np.flatnonzero(rot)
    s_world = np.asarray(slot_kind == KIND_WORLD, dtype=np.float64)[..., None]
    s_parent = np.asarray(slot_kind == KIND_PARENT, dtype=np.float64)[..., None]
    s_own = np.asarray(slot_kind == KIND_OWN, dtype=np.float64)[..., None]
    s_axis = np.asarray(slot_axis)
    joint_free = (slot_kind != KIND_NONE).any(axis=1)
    # Translation parameters: index into the flattened (P*3,) positions.
    trans = np.flatnonzero(kind == KIND_TRANS)
    pos_dof = np.full(P * 3, D, np.int64)  # the parameter moving each position channel (D: none)
    pos_dof[model.dof_slot[trans]] = trans
    pos_dof = np.asarray(pos_dof)

    prior_mask = np.asarray(np.where((sk.parents >= 0) & joint_free, 1.0, 0.0))[:, None]
    smooth_mask = np.asarray(joint_free, dtype=np.float64)[:, None]  # times the runtime weight
    lim = model.limits
    if lim is not None:
        lo = np.where(joint_free[:, None], lim.lower, -np.inf)
        hi = np.where(joint_free[:, None], lim.upper, np.inf)
        limited = np.isfinite(lo) | np.isfinite(hi)
        use_limits = bool(limited.any())
        groups: dict[str, list[int]] = {}
        for j, o in enumerate(lim.orders):
            groups.setdefault(o.upper(), []).append(j)
        group_list = [(o, np.array(js)) for o, js in groups.items()]
        gather_back = np.argsort(np.concatenate([js for _, js in group_list]))
        lo_j = np.asarray(np.where(np.isfinite(lo), lo, -1e9))
        hi_j = np.asarray(np.where(np.isfinite(hi), hi, 1e9))
        signs = np.asarray(lim.signs)
        lim_e = np.asarray(np.array([[_SAME[c] for c in o.upper()] for o in lim.orders]))
    else:
        use_limits = False
    # Constants are numpy arrays (an eager jnp.asarray compiles a tiny XLA program each, ~30 ms apiece
    # when loading the solver). Every static placement below is a gather or a mask, never a scatter
    # (`.at[].add` under `vmap` is a batched scatter, which XLA on CPU runs element by element: it was most
    # of the iteration's time).
    dj_np = model.dof_joint
    rot_np = kind != KIND_TRANS
    anc = _ancestors(sk.parents)  # anc[i, j]: j is i or an ancestor of i
    same = dj_np[:, None] == dj_np[None, :]
    # upper[d, e]: d's joint is a strict ancestor of e's (then e's joint's subtree is the pair's markers).
    upper = anc[dj_np[None, :], dj_np[:, None]] & ~same
    m_upper = np.asarray(upper, dtype=np.float64)
    m_same = np.asarray(same, dtype=np.float64)
    rot_f = np.asarray(rot_np, dtype=np.float64)[:, None]
    # Markers on each joint's subtree, as a (J, M) matrix: subtree sums of per-marker moments.
    sub_jm = np.asarray(anc[model.marker_joints].T, dtype=np.float64)
    # Priors: gvec is each rotation parameter's index into the (J * 3 slots) per-joint vectors (3J: a zero
    # entry); slot_is[s, e] is 1 where parameter e is its joint's slot s (the prior's part of H is spread
    # elementwise from these, see linearise: a (D, D) gather of the joints' 3x3 blocks was 6 % of an
    # iteration).
    gvec = np.asarray(np.where(rot_np, dj_np * 3 + model.dof_slot, 3 * J))
    slot_is = np.asarray((model.dof_slot[None, :] == np.arange(3)[:, None]) & rot_np[None, :], np.float64)
    is_trans = np.asarray(~rot_np, dtype=np.float64)
    trans_all = np.asarray(np.where(~rot_np, model.dof_slot, 0))

    def dense_normal_equations(x, r, wi, wp, a):
        """J^T W J and J^T W r in closed form from subtree moments of the markers (no Jacobian matrix).

        A marker x moves with a rotation parameter (axis a, pivot p) by ``a x x + v`` (v = -a x p), with a
        translation by ``v = a``. Summed over the markers below both parameters (those below the deeper
        joint of the two: its subtree's weight M0, first moment M1 = sum w x, second M2 = sum w x x^T):
        H_de = rot_d a_d . [rot_e (tr(M2) a_e - M2 a_e) + M1 x v_e] + v_d . [rot_e (a_e x M1) + M0 v_e],
        a (D, 6) @ (6, D) product; g_d = rot_d a_d . sum w x x r + v_d . sum w r. Coordinates relative
        to the markers' weighted centroid (no cancellation with a take far from the origin)."""
        c = jnp.sum(wi[:, None] * x, axis=0) / jnp.maximum(jnp.sum(wi), 1e-12)
        xc = x - c
        wx = wi[:, None] * xc
        per_marker = jnp.concatenate([wi[:, None], wx, (wx[:, :, None] * xc[:, None, :]).reshape(-1, 9),
                                      cross(wx, r), wi[:, None] * r], axis=1)  # (M, 19)
        mom = sub_jm @ per_marker  # (J, 19)
        k = mom[dof_joint]  # (D, 19): the subtree of each parameter's joint
        m0, m1, m2 = k[:, 0:1], k[:, 1:4], k[:, 4:13].reshape(-1, 3, 3)
        xr, rr = k[:, 13:16], k[:, 16:19]
        pc = wp[dof_joint] - c
        v = jnp.where(rot_f > 0, -cross(a, pc), a)
        tr = m2[:, 0, 0] + m2[:, 1, 1] + m2[:, 2, 2]
        n = jnp.einsum("dij,dj->di", m2, a)
        r1 = rot_f * (tr[:, None] * a - n) + cross(m1, v)
        r2 = rot_f * cross(a, m1) + m0 * v
        left = jnp.concatenate([rot_f * a, v], axis=1)
        p = left @ jnp.concatenate([r1, r2], axis=1).T
        pu = p * m_upper
        h = pu + pu.T + p * m_same
        g = jnp.sum(rot_f * a * xr + v * rr, axis=1)
        return h, g

    def fk(q, t, geom):
        lpos = jnp.concatenate([geom[0], t])[local_index] if P else geom[0]  # a gather, not a scatter
        wq_l, wp_l = [], []
        for level, (joints, pidx) in enumerate(fk_levels):
            lq, lp = q[joints], lpos[joints]
            if level == 0:
                wq, wp = lq, lp
            else:
                pq = wq_l[-1][pidx]
                wq, wp = quat_mul(pq, lq), wp_l[-1][pidx] + quat_apply(pq, lp)
            wq_l.append(wq)
            wp_l.append(wp)
        return jnp.concatenate(wq_l)[fk_inverse], jnp.concatenate(wp_l)[fk_inverse]

    def markers(wq, wp, geom):
        return wp[mj] + quat_apply(wq[mj], geom[1])

    def update(q, t, wq, delta):
        """New local rotations (J,4) and positions (P,3) after the step ``delta`` (D,)."""
        d3 = jnp.concatenate([delta, jnp.zeros(1)])[jnp.asarray(slot_dof)]  # (J, 3)
        dt = jnp.concatenate([delta, jnp.zeros(1)])[pos_dof].reshape(P, 3)
        return _apply_slots(q, wq, d3), t + dt

    def _apply_slots(q, wq, d3):
        parent_q = jnp.concatenate([wq, jnp.array([[1.0, 0.0, 0.0, 0.0]])])[jnp.asarray(parent_or_self)]
        v = d3[..., None] * s_axis  # (J, 3 slots, 3)
        wl = jnp.sum(v * s_world, axis=1)
        left = quat_apply(quat_conj(parent_q), wl) + jnp.sum(v * s_parent, axis=1)
        right = jnp.sum(v * s_own, axis=1)
        qn = quat_mul(quat_mul(quat_from_rotvec(left), q), quat_from_rotvec(right))
        return qn / jnp.linalg.norm(qn, axis=-1, keepdims=True)

    def prior_values(q, wq, d3, qref, kw):
        """(J, K) per-joint prior and limit residuals of the rotations after the slot step d3."""
        return prior_terms(_apply_slots(q, wq, d3), qref, kw)[0]

    def jl_inv(theta, v):
        """The inverse left Jacobian of SO(3) at rotation vectors theta (J, 3) applied to v (J, S, 3):
        log(exp(d) R) = theta + J_l^-1(theta) d + O(d^2)."""
        t2 = jnp.sum(theta * theta, axis=-1)[:, None, None]
        small = t2 < 1e-6
        t2s = jnp.where(small, 1.0, t2)
        tn = jnp.sqrt(t2s)
        c = jnp.where(small, 1.0 / 12.0 + t2 / 720.0,
                      1.0 / t2s - (1.0 + jnp.cos(tn)) / (2.0 * tn * jnp.sin(jnp.where(small, 1.0, tn))))
        th = jnp.broadcast_to(theta[:, None, :], v.shape)
        tv = cross(th, v)
        return v - 0.5 * tv + c * cross(th, tv)

    def prior_terms(qn, qref, kw, left=None):
        """Per-joint residuals (J, K) and, given each slot's rotation axis as a left increment in the
        parent frame (J, 3, 3), their Jacobian (J, K, 3): analytic (inverse left Jacobian of the
        logarithm; the Euler-rate matrix for the limits). kw: the runtime weights (`kernel_weights`)."""
        sw, prior_w, lim_w = kw[0], prior_mask * kw[3], kw[4]
        theta = quat_to_rotvec(qn)
        vals = [prior_w * theta]
        jacs = [] if left is None else [prior_w[:, :, None] * jnp.swapaxes(jl_inv(theta, left), 1, 2)]
        if use_smooth:
            smooth_w = smooth_mask * sw
            rel = quat_mul(quat_conj(qref), qn)
            phi = quat_to_rotvec(rel)
            vals.append(smooth_w * phi)
            if left is not None:
                lref = quat_apply(quat_conj(qref)[:, None, :], left)
                jacs.append(smooth_w[:, :, None] * jnp.swapaxes(jl_inv(phi, lref), 1, 2))
        if use_limits:
            raw = jnp.concatenate([quat_to_euler(qn[js], o) for o, js in group_list], axis=0)[gather_back]
            ang = raw * signs
            vals.append(lim_w * (jax.nn.relu(ang - hi_j) - jax.nn.relu(lo_j - ang)))
            if left is not None:
                # Intrinsic Euler angles: a left increment d = E(a) da, E's columns the rotated axes.
                q0 = quat_from_rotvec(raw[:, :1] * lim_e[:, 0])
                q01 = quat_mul(q0, quat_from_rotvec(raw[:, 1:2] * lim_e[:, 1]))
                E = jnp.stack([lim_e[:, 0], quat_apply(q0, lim_e[:, 1]), quat_apply(q01, lim_e[:, 2])], -1)
                # E^-1 by the adjugate (rows: cross products of E's columns over the determinant): a
                # batched jnp.linalg.solve of 3x3 systems is a LAPACK call per matrix on CPU.
                e0, e1, e2 = E[..., 0], E[..., 1], E[..., 2]
                adj = jnp.stack([cross(e1, e2), cross(e2, e0), cross(e0, e1)], axis=1)
                det = jnp.sum(e0 * adj[:, 0], axis=-1)[:, None, None]
                det = jnp.where(jnp.abs(det) > 1e-12, det, 1e-12)
                da = jnp.einsum("jab,jsb->jas", adj, left) / det  # (J, 3 angles, 3 slots)
                active = ((ang > hi_j) | (ang < lo_j))[:, :, None]
                jacs.append(jnp.where(active, lim_w * signs[:, :, None] * da, 0.0))
        v = jnp.concatenate(vals, axis=-1)
        return v, (None if left is None else jnp.concatenate(jacs, axis=1))

    def slot_left_axes(q, wq):
        """(J, 3 slots, 3) each slot's rotation axis as a left increment of the local rotation in the
        parent's frame: world axes brought into the parent frame, parent-frame axes as they are, own-frame
        axes rotated by the local rotation (q exp(r) = exp(R r) q)."""
        parent_q = jnp.concatenate([wq, jnp.array([[1.0, 0.0, 0.0, 0.0]])])[jnp.asarray(parent_or_self)]
        world = quat_apply(quat_conj(parent_q)[:, None, :], s_axis)
        own = quat_apply(q[:, None, :], s_axis)
        return s_world * world + s_parent * s_axis + s_own * own

    def evaluate(q, t, obs, w, qref, tref, geom):
        """Total cost, and what the linearisation needs."""
        wq, wp = fk(q, t, geom)
        x = markers(wq, wp, geom)
        r = x - obs
        s2 = jnp.sum(r * r, axis=-1)
        c2 = geom[2][2]
        data = jnp.sum(w * 0.5 * c2 * jnp.log1p(s2 / c2))
        wi = w / (1.0 + s2 / c2)
        pv = prior_terms(q, qref, geom[2])[0]
        cost = data + 0.5 * jnp.sum(pv * pv)
        if use_smooth:
            dt = (t - tref) * geom[2][1]
            cost = cost + 0.5 * jnp.sum(dt * dt)
        return cost, (wq, wp, x, r, wi, pv)

    def cost_only(q, t, obs, w, qref, tref, geom):
        return evaluate(q, t, obs, w, qref, tref, geom)[0]

    def linearise(q, t, aux, qref, tref, geom):
        """H and g at (q, t) from its evaluation ``aux`` (no forward kinematics here)."""
        wq, wp, x, r, wi, pv = aux
        parent_q = jnp.concatenate([wq, jnp.array([[1.0, 0.0, 0.0, 0.0]])])[dof_parent]
        own_q = wq[dof_joint]
        a = jnp.where(k_world[:, None], axis,
                      jnp.where(k_own[:, None], quat_apply(own_q, axis), quat_apply(parent_q, axis)))
        h, g = dense_normal_equations(x, r, wi, wp, a)
        # Per-joint priors and limits: their Jacobian with respect to each joint's 3 slots.
        _, jp = prior_terms(q, qref, geom[2], slot_left_axes(q, wq))  # (J, K, 3)
        hb = jnp.einsum("jks,jkt->jst", jp, jp)  # (J, 3, 3)
        gb = jnp.einsum("jks,jk->js", jp, pv).reshape(-1)
        # H's prior part: each rotation parameter's row of its joint's block (D, 3), spread over the
        # columns by their slot, masked to the same joint: elementwise, no (D, D) gather.
        rows = jnp.concatenate([hb.reshape(3 * J, 3), jnp.zeros((1, 3))])[gvec]
        h = h + m_same * (rows[:, 0:1] * slot_is[0] + rows[:, 1:2] * slot_is[1] + rows[:, 2:3] * slot_is[2])
        g = g + jnp.concatenate([gb, jnp.zeros(1)])[gvec]
        if use_smooth:
            sw2 = geom[2][1] ** 2
            h = h + jnp.diag(sw2 * is_trans)
            g = g + sw2 * is_trans * (t - tref).reshape(-1)[trans_all] if P else g
        return h, g

    def normal_equations(q, t, obs, w, qref, tref, geom):
        cost, aux = evaluate(q, t, obs, w, qref, tref, geom)
        h, g = linearise(q, t, aux, qref, tref, geom)
        return cost, h, g, aux[0]

    def propose(q, t, lam, aux, w, qref, tref, geom):
        """The LM step of one frame from (q, t) (evaluated: ``aux``): the trial point, and how far the
        step moves the markers (RMS, from the linearisation) and its largest component."""
        wsum = jnp.maximum(jnp.sum(w), 1e-12)
        h, g = linearise(q, t, aux, qref, tref, geom)
        hd = jnp.diagonal(h)
        damp = lam * (hd + 1e-9 * (1.0 + jnp.max(hd))) + 1e-12
        # H is symmetric: no symmetrisation (jnp.linalg.cholesky's (H + H^T) / 2 was a second pass over
        # H), and its transpose is the column-major matrix LAPACK wants (a free relayout).
        chol = jax.lax.linalg.cholesky(jnp.swapaxes(h + jnp.diag(damp), 0, 1), symmetrize_input=False)
        step = -jax.scipy.linalg.cho_solve((chol, True), g)
        step = jnp.where(jnp.isfinite(step), step, 0.0)
        qn, tn = update(q, t, aux[0], step)
        # step' H step from the system solved, (H + diag(damp)) step = -g: no product with H.
        moved = jnp.sqrt(jnp.maximum(-(step @ g) - jnp.sum(damp * step * step), 0.0) / wsum)
        return qn, tn, moved, jnp.max(jnp.abs(step))

    def judge(q, t, lam, cost, aux, done, iters, qn, tn, moved, big, first, obs, w, qref, tref, geom):
        """Evaluate the trial point (qn, tn) of one frame and accept it when the cost goes down (always
        the first, the starting point itself). One forward kinematics per iteration: the trial point's
        evaluation becomes the next linearisation point. A frame already ``done`` is left as it is."""
        cn, auxn = evaluate(qn, tn, obs, w, qref, tref, geom)
        accept = ((cn <= cost) & jnp.isfinite(cn) & ~done) | first
        # Converged when the step moves the markers by less than move_tol: a weakly determined direction
        # (an unobservable twist) that creeps on does not keep a frame going. Or when the step is tiny in
        # every parameter.
        small = (moved < geom[2][5]) | (big < geom[2][6])
        conv = (accept & small & ~first) | (lam > 1e12)
        q, t, cost, aux = jax.tree_util.tree_map(lambda new, old: jnp.where(accept, new, old),
                                                 (qn, tn, cn, auxn), (q, t, cost, aux))
        keep = done | first
        lam = jnp.where(keep, lam, jnp.where(accept, jnp.maximum(lam / 3.0, 1e-10), lam * 4.0))
        iters = iters + jnp.where(keep, 0, 1)
        return q, t, lam, cost, aux, done | conv, iters

    # vmap inside the loop, not around it: a vmapped while loop is traced and batched again until its
    # carry's batching settles (about three traces of the body; tracing was most of the time to load the
    # solver from the persistent cache). And the loop evaluates first, then proposes the next step, so
    # that the evaluation is traced once (the starting point is the first "trial"). Same semantics: the
    # loop runs until every frame of the chunk has converged (or n_iter iterations), so a chunk of easy
    # frames stops early.
    b_judge = jax.vmap(judge, in_axes=(0,) * 11 + (None,) + (0,) * 4 + (None,))
    b_propose = jax.vmap(propose, in_axes=(0,) * 7 + (None,))
    n_prior = 3 + 3 * use_smooth + 3 * use_limits  # prior residuals per joint
    M = model.n_markers

    def solve_chunk(q, t, obs, w, qref, tref, n_iter, lam0, geom):
        """Up to n_iter LM iterations of a chunk of frames (leading axis): q, t, lam, cost, done, iters."""
        b = q.shape[0]
        inf = jnp.full(b, jnp.inf)
        aux = (jnp.zeros((b, J, 4)), jnp.zeros((b, J, 3)), jnp.zeros((b, M, 3)), jnp.zeros((b, M, 3)),
               jnp.zeros((b, M)), jnp.zeros((b, J, n_prior)))

        def body(state):
            k, q, t, lam, cost, aux, done, iters, qn, tn, moved, big = state
            q, t, lam, cost, aux, done, iters = b_judge(q, t, lam, cost, aux, done, iters, qn, tn, moved, big,
                                                        k == 0, obs, w, qref, tref, geom)
            qn, tn, moved, big = jax.lax.cond(
                (k < n_iter) & ~jnp.all(done), lambda: b_propose(q, t, lam, aux, w, qref, tref, geom),
                lambda: (q, t, moved, big))
            return k + 1, q, t, lam, cost, aux, done, iters, qn, tn, moved, big

        state = (jnp.array(0), q, t, lam0, inf, aux, jnp.zeros(b, bool), jnp.zeros(b, jnp.int64), q, t, inf,
                 inf)
        out = jax.lax.while_loop(lambda s: (s[0] <= n_iter) & ~jnp.all(s[6]), body, state)
        _, q, t, lam, cost, aux, done, iters = out[:8]
        return q, t, lam, cost, done, iters

    def solve_call(q, t, obs, w, qref, tref, n_iter, lam0, geom):
        """Several chunks (leading axis C, then B frames) one after the other, each with its own early
        exit, in one call: a call costs about a millisecond of dispatch and transfers, a 32-frame chunk
        iteration about two. A chunk with n_iter 0 (padding) is skipped."""
        def one(args):
            q, t, obs, w, qref, tref, n, lam = args
            return jax.lax.cond(n > 0, lambda: solve_chunk(q, t, obs, w, qref, tref, n, lam, geom),
                                lambda: (q, t, lam, jnp.zeros_like(lam), jnp.zeros(lam.shape, bool),
                                         jnp.zeros(lam.shape, jnp.int64)))

        return jax.lax.map(one, (q, t, obs, w, qref, tref, n_iter, lam0))

    return {"jit": jax.jit(solve_call), "chunk": jax.jit(solve_chunk), "normal_equations": normal_equations,
            "update": update,
            "cost": cost_only, "fk": fk, "markers": markers, "propose": propose, "judge": judge,
            "prior_values": prior_values}


@lru_cache(maxsize=32)
def _compiled(model_key, model_ref, use_smooth: bool, batch: int, per_call: int):
    """The compiled solver for one model, chunk size and chunks per call, and its compile time (s)."""
    from mocap._jax import configure_jax

    jax = configure_jax()
    import jax.numpy as jnp

    model = model_ref()
    f = _kernel(model, use_smooth)
    sk = model.skeleton
    J, P, M = sk.n_joints, len(sk.position_joints), model.n_markers
    t0 = time.perf_counter()
    f64, z = jnp.float64, jax.ShapeDtypeStruct  # shapes only: no eager array (each a tiny compile)
    c, b = per_call, batch
    spec = (z((c, b, J, 4), f64), z((c, b, P, 3), f64), z((c, b, M, 3), f64), z((c, b, M), f64),
            z((c, b, J, 4), f64), z((c, b, P, 3), f64), z((c,), jnp.int64), z((c, b), f64),
            (z((J, 3), f64), z((M, 3), f64), z((7,), f64)))
    compiled = f.lower(*spec).compile()
    return compiled, time.perf_counter() - t0


class _Ref:
    """Holds the model for the lru_cache (which hashes the key, not the arrays)."""

    def __init__(self, model):
        self.model = model

    def __call__(self):
        return self.model

    def __hash__(self):
        return 0

    def __eq__(self, other):
        return isinstance(other, _Ref)


def compiled_solver(model: IKModel, opts: IKOptions, use_smooth: bool, batch: int):
    """(compiled function, compile seconds: 0 when it was compiled before in this process). No setting
    but the chunk shape keys it: the others are runtime arguments (`kernel_weights`)."""
    hit = _compiled.cache_info().hits
    fn, secs = _compiled(model.key, _Ref(model), use_smooth, batch, int(opts.chunks_per_call))
    return fn, (0.0 if _compiled.cache_info().hits > hit else secs)


# ------------------------------------------------------------------------------------------- the driver


@dataclass(frozen=True, eq=False)
class IKResult:
    """rotations (F, J, 4), positions (F, P, 3); iterations (F,), converged (F,) bool, cost (F,);
    compile_s and solve_s seconds; calls: calls of the compiled solver (each up to chunks_per_call
    chunks)."""

    rotations: np.ndarray
    positions: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    cost: np.ndarray
    compile_s: float
    solve_s: float
    calls: int


def solve_frames(model: IKModel, observed, rotations, positions, options: IKOptions | None = None,
                 reference=None) -> IKResult:
    """Fit every frame: observed (F, M, 3) metres (NaN = missing), initial local rotations (F, J, 4) and
    position channels (F, P, 3); ``reference`` (rotations, positions) for the temporal prior (used when
    ``options.smooth_weight`` > 0). Frames are independent (solved in parallel chunks)."""
    from mocap._jax import bucket, configure_jax

    configure_jax()
    opts = options or IKOptions()
    obs = np.asarray(observed, np.float64)
    F, M = obs.shape[:2]
    sk = model.skeleton
    vis = np.isfinite(obs).all(axis=-1)
    w = np.where(vis, model.marker_weights[None, :], 0.0)
    obs = np.where(vis[..., None], obs, 0.0)
    q = np.array(rotations, np.float64, copy=True)
    t = np.array(positions, np.float64, copy=True)
    # One kernel serves both passes: the temporal prior's weights are arguments (0 in a plain pass).
    use_smooth = reference is not None and (opts.smooth_weight > 0 or opts.smooth_translation_weight > 0)
    weights = kernel_weights(opts, use_smooth)
    if use_smooth:
        qref = np.asarray(reference[0], np.float64)
        tref = np.asarray(reference[1], np.float64)
    else:
        qref, tref = q, t
    geom = (np.asarray(sk.offsets, np.float64), np.asarray(model.marker_offsets, np.float64), weights)
    lam = np.full(F, float(opts.initial_lambda))
    iters = np.zeros(F, np.int64)
    done = np.zeros(F, bool)
    cost = np.full(F, np.nan)
    compile_s = 0.0
    solve_s = 0.0
    calls = 0
    if F == 0 or model.n_dofs == 0:
        return IKResult(q, t, iters, np.ones(F, bool), np.zeros(F), 0.0, 0.0, 0)
    big = min(bucket(F, min(opts.small_chunk, opts.chunk)), opts.chunk)
    per = max(int(opts.chunks_per_call), 1)
    todo = np.arange(F)
    n_iter = opts.first_iterations
    used = 0
    while todo.size and used < opts.max_iterations:
        n_iter = min(n_iter, opts.max_iterations - used)
        size = opts.small_chunk if todo.size <= opts.small_chunk else big
        fn, secs = compiled_solver(model, opts, True, size)
        compile_s += secs
        t0 = time.perf_counter()
        # Dispatch every call before reading any result (JAX runs them asynchronously meanwhile).
        pending = []
        for start in range(0, todo.size, size * per):
            idx = todo[start:start + size * per]
            pad = np.concatenate([idx, np.full(size * per - idx.size, idx[-1])])
            n_chunk = np.where(np.arange(per) * size < idx.size, n_iter, 0).astype(np.int64)

            def blocks(a, pad=pad, size=size):
                return a[pad].reshape((per, size) + a.shape[1:])

            out = fn(blocks(q), blocks(t), blocks(obs), blocks(w), blocks(qref), blocks(tref), n_chunk,
                     blocks(lam), geom)
            pending.append((idx, out))
            calls += 1
        for idx, out in pending:
            qo, to, lo, co, do, io = (np.asarray(a).reshape((per * size,) + a.shape[2:]) for a in out)
            n = idx.size
            q[idx], t[idx], lam[idx], cost[idx] = qo[:n], to[:n], lo[:n], co[:n]
            done[idx] = do[:n]
            iters[idx] += io[:n]
        solve_s += time.perf_counter() - t0
        used += n_iter
        todo = np.flatnonzero(~done)
        n_iter = opts.more_iterations
    return IKResult(q, t, iters, done, cost, compile_s, solve_s, calls)

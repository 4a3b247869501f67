"""Joint Gauss-Newton refinement of poses and subject geometry ("bundle adjustment" of the skeleton).

Unknowns: per frame the root translation and every joint's rotation (its channels' degrees of freedom), and
for the whole take the bone offsets and (optionally) the marker offsets. Residuals: every visible marker's
model position minus its observed position (weighted), plus a Tikhonov term ``mu |theta - prior|^2`` on the
geometry. Derivatives are analytic: a marker's derivative with respect to a world-frame rotation increment
about the unit axis u at an ancestor joint k is ``u x (x - p_k)``; with respect to a bone offset o_k it is
the parent's world rotation, to its own offset the segment's. The per-frame pose blocks are eliminated
(Schur complement, batched over frames), the geometry solved, the poses back-substituted; a step that does
not lower the cost is halved.
"""

from __future__ import annotations

import numpy as np

from mocap.solve._segment_math import axis_rotation


def _fk(parents, local, root_pos, offsets):
    F, n = local.shape[:2]
    rw = np.empty_like(local)
    pw = np.empty((F, n, 3))
    for j, p in enumerate(parents):
        if p < 0:
            rw[:, j] = local[:, j]
            pw[:, j] = root_pos[j] if j in root_pos else offsets[j]
        else:
            rw[:, j] = np.matmul(rw[:, p], local[:, j])
            pw[:, j] = pw[:, p] + np.einsum("fij,j->fi", rw[:, p], offsets[j])
    return rw, pw


def _markers(plan, rw, pw, moff):
    return pw[:, plan.mjoint] + np.einsum("fmij,mj->fmi", rw[:, plan.mjoint], moff)


def _cost(plan, parents, local, root_pos, offsets, moff, y, w, mu, theta, prior):
    rw, pw = _fk(parents, local, root_pos, offsets)
    r = _markers(plan, rw, pw, moff) - y
    return float(np.sum(w[..., None] * r * r) + mu * np.sum((theta - prior) ** 2))


def bundle_adjust(plan, parents, local, root_pos, offsets, moff, y, w, bones, fit_markers, mu, prior_o,
                  prior_d, iterations=10, damping=1e-6, tol=1e-7, max_turn=np.inf):
    """Returns refined (local (F, J, 3, 3), root_pos {j: (F, 3)}, offsets (J, 3), moff (M, 3), costs)."""
    F, n = local.shape[:2]
    M = y.shape[1]
    local = local.copy()
    root_pos = {j: p.copy() for j, p in root_pos.items()}
    offsets = offsets.copy()
    moff = moff.copy()
    # Pose columns: (joint, kind, channel) with kind 't' root translation, 'b' ball axis, 'c' channel axis.
    cols = []
    for j in range(n):
        if j in root_pos:
            cols += [(j, "t", k) for k in range(3)]
        ax = plan.axes[j]
        if ax is None:
            cols += [(j, "b", k) for k in range(3)]
        else:
            cols += [(j, "c", k) for k in range(ax.shape[0])]
    D = len(cols)
    rot_cols = np.array([c for c, (_, kind, _) in enumerate(cols) if kind != "t"], dtype=np.int64)
    bone_col = {k: 3 * i for i, k in enumerate(bones)}
    nb = 3 * len(bones)
    P = nb + (3 * M if fit_markers else 0)
    anc = [set() for _ in range(n)]  # ancestors-or-self of each joint
    for j in range(n):
        k = j
        while k >= 0:
            anc[j].add(k)
            k = parents[k]
    prior = np.concatenate([prior_o[bones].ravel()] + ([prior_d.ravel()] if fit_markers else []))

    def theta_of(o, d):
        return np.concatenate([o[bones].ravel()] + ([d.ravel()] if fit_markers else []))

    sw = np.sqrt(w)
    lam = damping
    costs = [_cost(plan, parents, local, root_pos, offsets, moff, y, w, mu, theta_of(offsets, moff), prior)]
    for _ in range(iterations):
        rw, pw = _fk(parents, local, root_pos, offsets)
        xm = _markers(plan, rw, pw, moff)
        r = (xm - y) * sw[..., None]
        jp = np.zeros((F, M, 3, D))
        jg = np.zeros((F, M, 3, P))
        for c, (j, kind, k) in enumerate(cols):
            ms = np.flatnonzero([j in anc[plan.mjoint[m]] for m in range(M)])
            if not ms.size:
                continue
            if kind == "t":
                jp[:, ms, k, c] = 1.0
                continue
            if kind == "b":
                u = np.zeros((F, 3))
                u[:, k] = 1.0
            else:
                base = rw[:, parents[j]] if (k == 0 and parents[j] >= 0) else (
                    np.broadcast_to(np.eye(3), (F, 3, 3)) if k == 0 else rw[:, j])
                u = np.einsum("fij,j->fi", base, plan.axes[j][k])
            view = jp[:, :, :, c]
            view[:, ms] = np.cross(u[:, None], xm[:, ms] - pw[:, j, None])
        for m in range(M):
            jm = plan.mjoint[m]
            for k in anc[jm]:
                if k in bone_col:
                    jg[:, m, :, bone_col[k]:bone_col[k] + 3] = rw[:, parents[k]]
            if fit_markers:
                jg[:, m, :, nb + 3 * m:nb + 3 * m + 3] = rw[:, jm]
        jp *= sw[..., None, None]
        jg *= sw[..., None, None]
        jp = jp.reshape(F, 3 * M, D)
        jg = jg.reshape(F, 3 * M, P)
        rr = r.reshape(F, 3 * M)
        hpp = np.matmul(jp.swapaxes(1, 2), jp)
        hpg = np.matmul(jp.swapaxes(1, 2), jg)
        gp = np.einsum("fkd,fk->fd", jp, rr)
        hgg = np.einsum("fkp,fkq->pq", jg, jg)
        theta = theta_of(offsets, moff)
        gg = np.einsum("fkp,fk->p", jg, rr) + mu * (theta - prior)
        hgg[np.diag_indices(P)] += mu
        accepted = False
        for _ in range(8):  # Levenberg-Marquardt: raise the damping until the cost goes down
            hpp_l = hpp.copy()
            hpp_l[:, np.arange(D), np.arange(D)] += lam
            x = np.linalg.solve(hpp_l, np.concatenate([hpg, gp[..., None]], axis=2))  # (F, D, P + 1)
            s = hgg + lam * np.eye(P) - np.einsum("fdp,fdq->pq", hpg, x[..., :P])
            b = -gg + np.einsum("fdp,fd->p", hpg, x[..., P])
            dg = np.linalg.solve(s, b)
            dp = -x[..., P] - np.einsum("fdp,p->fd", x[..., :P], dg)
            # A per-frame trust region: no joint turns by more than max_turn radians in one step (a frame
            # far from its solution must not make the whole step fail).
            big = np.abs(dp[:, rot_cols]).max(axis=1) if rot_cols.size else np.zeros(F)
            dp = dp * np.minimum(1.0, max_turn / np.maximum(big, 1e-300))[:, None]
            new = _apply(plan, parents, cols, rw, local, root_pos, offsets, moff, dp, dg, bones, fit_markers,
                         nb)
            c_new = _cost(plan, parents, *new, y, w, mu, theta_of(new[2], new[3]), prior)
            if c_new < costs[-1]:
                local, root_pos, offsets, moff = new
                costs.append(c_new)
                lam = max(lam / 4.0, 1e-9)
                accepted = True
                break
            lam *= 6.0
        if not accepted or costs[-2] - costs[-1] < tol * costs[-2]:
            break
    return local, root_pos, offsets, moff, costs


def _apply(plan, parents, cols, rw, local, root_pos, offsets, moff, dp, dg, bones, fit_markers, nb):
    F, n = local.shape[:2]
    local = local.copy()
    root_pos = {j: p.copy() for j, p in root_pos.items()}
    omega = np.zeros((F, n, 3))  # ball joints: world-frame increment
    chan = {}
    for c, (j, kind, k) in enumerate(cols):
        if kind == "t":
            root_pos[j][:, k] += dp[:, c]
        elif kind == "b":
            omega[:, j, k] = dp[:, c]
        else:
            chan.setdefault(j, {})[k] = dp[:, c]
    for j in range(n):
        ax = plan.axes[j]
        if ax is None:
            th = np.linalg.norm(omega[:, j], axis=-1)
            u = omega[:, j] / np.maximum(th, 1e-300)[:, None]
            d = axis_rotation(u, th)
            if parents[j] >= 0:
                rp = rw[:, parents[j]]
                d = np.matmul(rp.swapaxes(-1, -2), np.matmul(d, rp))
            local[:, j] = np.matmul(d, local[:, j])
        elif j in chan:
            if 0 in chan[j]:
                r0 = axis_rotation(np.broadcast_to(ax[0], (F, 3)), chan[j][0])
                local[:, j] = np.matmul(r0, local[:, j])
            if 1 in chan[j]:
                r1 = axis_rotation(np.broadcast_to(ax[1], (F, 3)), chan[j][1])
                local[:, j] = np.matmul(local[:, j], r1)
    offsets = offsets.copy()
    offsets[bones] += dg[:nb].reshape(-1, 3)
    moff = moff + dg[nb:].reshape(-1, 3) if fit_markers else moff
    return local, root_pos, offsets, moff

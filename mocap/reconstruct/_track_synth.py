"""Synthetic unlabelled 3D points from true marker trajectories, for testing and benchmarking tracking,
labelling and gap filling without the triangulation: noise, dropouts, occlusion gaps, ghost points
(uniform in the volume, and near real markers for a few frames), shuffled order within each frame.
"""

from __future__ import annotations

import numpy as np

from mocap.markerset import Markers
from mocap.reconstruct.points import Points3D

__all__ = ["synthetic_points"]


def synthetic_points(markers: Markers, *, seed: int = 0, noise: float = 0.0003, dropout: float = 0.002,
                     gaps_per_marker: float = 4.0, max_gap: int = 40, ghosts_per_frame: float = 0.3,
                     near_ghosts_per_frame: float = 0.05, near_ghost_distance=(0.01, 0.03),
                     near_ghost_frames=(1, 6)) -> tuple[Points3D, np.ndarray]:
    """Points3D of ``markers`` (metres) and the (F, M) bool mask of the true samples kept.

    noise: Gaussian, metres per axis; dropout: probability a sample is lost; gaps_per_marker: mean number
    of occlusion gaps per marker (lengths uniform in 1..max_gap frames); ghosts_per_frame: Poisson mean of
    points uniform in the bounding box of the markers grown by 0.5 m; near_ghosts_per_frame: Poisson mean
    of ghosts starting next to a random visible marker (offset of ``near_ghost_distance`` metres, fixed,
    following it for ``near_ghost_frames`` frames). ``label`` holds the true marker index (-1 ghosts),
    ``label_names`` the marker names; residual 0.2 px, 3 cameras."""
    rng = np.random.default_rng(seed)
    x = np.asarray(markers.positions, dtype=np.float64)
    n_f, n_m = x.shape[:2]
    keep = np.isfinite(x).all(axis=-1) & (rng.random((n_f, n_m)) >= dropout)
    n_gaps = rng.poisson(gaps_per_marker, n_m)
    for m in range(n_m):
        for _ in range(int(n_gaps[m])):
            length = int(rng.integers(1, max_gap + 1))
            s = int(rng.integers(0, max(1, n_f - length)))
            keep[s:s + length, m] = False
    f_idx, m_idx = np.nonzero(keep)
    xyz = [x[f_idx, m_idx] + rng.normal(0, noise, (f_idx.size, 3))]
    frames, labels = [f_idx], [m_idx]
    fin = np.isfinite(x).all(axis=-1)
    if fin.any():
        lo = np.nanmin(x.reshape(-1, 3), axis=0) - 0.5
        hi = np.nanmax(x.reshape(-1, 3), axis=0) + 0.5
        ng = rng.poisson(ghosts_per_frame, n_f)
        gf = np.repeat(np.arange(n_f), ng)
        xyz.append(rng.uniform(lo, hi, (gf.size, 3)))
        frames.append(gf)
        labels.append(np.full(gf.size, -1))
        nn = rng.poisson(near_ghosts_per_frame, n_f)
        starts = np.repeat(np.arange(n_f), nn)
        for s in starts.tolist():
            vis = np.flatnonzero(fin[s])
            if not vis.size:
                continue
            m = int(rng.choice(vis))
            d = rng.normal(size=3)
            d *= rng.uniform(*near_ghost_distance) / np.linalg.norm(d)
            length = int(rng.integers(near_ghost_frames[0], near_ghost_frames[1] + 1))
            ff = np.arange(s, min(n_f, s + length))
            ff = ff[fin[ff, m]]
            xyz.append(x[ff, m] + d + rng.normal(0, noise, (ff.size, 3)))
            frames.append(ff)
            labels.append(np.full(ff.size, -1))
    xyz_a = np.concatenate(xyz)
    fr = np.concatenate(frames)
    lab = np.concatenate(labels)
    # Sort by frame, shuffled within each frame.
    order = np.lexsort((rng.random(fr.size), fr))
    pts = Points3D(fr[order], xyz_a[order], np.full(fr.size, 0.2), np.full(fr.size, 3), n_f,
                   label=lab[order], label_names=markers.names)
    return pts, keep

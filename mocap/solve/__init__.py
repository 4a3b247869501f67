"""Solving: labelled markers to joint angles (subject calibration, segment frames, IK; docs/solving.md).

`solve(markers, skeleton, markerset, *, static=None, fit_skeleton=False, options=None) -> SolveResult`
is the stage's entry point; `SolveOptions` its options. Imported lazily (JAX loads on the first solve)."""

from __future__ import annotations

__all__ = ["SolveOptions", "SolveResult", "solve"]


def __getattr__(name):
    if name in __all__:
        from mocap.solve import solver

        return getattr(solver, name)
    raise AttributeError(f"module 'mocap.solve' has no attribute {name!r}")

"""Post-processing of motions: pure functions that take a `Motion` (or marker trajectories) and return a
new one; nothing is modified in place. See ``docs/editing.md``.

- timeline: `cut`, `copy`, `paste`, `concat`, `loop` (``mocap.edit.timeline``)
- time: `speed`, `resample`, `timewarp`, `reverse` (``mocap.edit.timing``)
- space: `rotate`, `translate`, `scale` (``mocap.edit.spatial``), `mirror` (``mocap.edit.mirroring``)
- motion warping: `warp`, `Key`, `pose_keys` (``mocap.edit.warping``)
- signal processing: `butterworth`, `savgol`, `gaussian`, `median` (``mocap.edit.filters``) and
  `filter_markers` for (F, M, 3) marker arrays with NaN gaps and `filter_marker_take` for `Markers`
  (``mocap.edit.markers``)
- scripts: `run_script` (``mocap.edit.script``)

Frames count from 0; ranges are inclusive; lengths are in the motion's units (metres inside the library),
Z-up. The submodules are imported on first use, so importing ``mocap.edit`` is cheap.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "cut": "timeline", "copy": "timeline", "paste": "timeline", "concat": "timeline", "loop": "timeline",
    "speed": "timing", "resample": "timing", "timewarp": "timing", "reverse": "timing",
    "rotate": "spatial", "translate": "spatial", "scale": "spatial", "mirror": "mirroring",
    "warp": "warping", "Key": "warping", "pose_keys": "warping",
    "butterworth": "filters", "savgol": "filters", "gaussian": "filters", "median": "filters",
    "filter_markers": "markers", "filter_marker_take": "markers", "run_script": "script",
}

__all__ = sorted(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"mocap.edit.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'mocap.edit' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_WHERE))

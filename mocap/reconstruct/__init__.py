"""3D reconstruction: 2D detections to labelled 3D marker trajectories (see docs/reconstruction.md).

Entry points: `reconstruct` (detections + calibrated rig -> `ReconstructionResult`) and
`reconstruct_session` (everything from a session folder); `ReconstructOptions` holds the settings.
"""

from mocap.reconstruct.options import ReconstructOptions
from mocap.reconstruct.pipeline import (
    ReconstructionResult,
    reconstruct,
    reconstruct_points,
    reconstruct_session,
)
from mocap.reconstruct.points import Points3D

__all__ = ["ReconstructOptions", "ReconstructionResult", "Points3D", "reconstruct", "reconstruct_points",
           "reconstruct_session"]

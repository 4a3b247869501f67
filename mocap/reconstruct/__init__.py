"""3D reconstruction: 2D detections to labelled 3D marker trajectories (see docs/reconstruction.md)."""

"""Solving: labelled markers to joint angles (subject calibration, segment frames, IK; docs/solving.md)."""

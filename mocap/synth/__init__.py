"""Synthetic multi-camera captures with exact ground truth (``mocap synth``): a built-in subject and
motions, a camera rig, 2D marker detections with realistic defects, calibration board images and a wand
wave. Every later stage is tested on these."""

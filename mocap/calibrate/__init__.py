"""Camera calibration (``mocap calibrate``): intrinsics from board images, extrinsics from a wand wave or
board views seen by several cameras, and the world frame from a board lying on the floor. Board
specifications (``checkerboard:...`` / ``charuco:...`` strings) are in ``mocap.calibrate.boards``; the
stage entry points are `calibrate` and `calibrate_session` (``mocap.calibrate.pipeline``)."""

from mocap.calibrate.pipeline import CalibrateOptions, CalibrationResult, calibrate, calibrate_session

__all__ = ["CalibrateOptions", "CalibrationResult", "calibrate", "calibrate_session"]

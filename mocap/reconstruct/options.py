"""`ReconstructOptions`: every setting of the reconstruct stage (the command line's options and
``session.toml``'s ``[reconstruct]`` table map onto its fields by name)."""

from __future__ import annotations

from dataclasses import dataclass

from mocap.errors import UsageError

__all__ = ["ReconstructOptions", "SMOOTHING"]

SMOOTHING = ("gcv", "cutoff", "none")


@dataclass(frozen=True)
class ReconstructOptions:
    """Thresholds in pixels (raw image), gaps in frames.

    min_cameras: cameras a point of unlabelled blobs needs (at least 2; 3 rejects most wrong pairings);
    epipolar_px: symmetric epipolar distance allowed for a candidate pair; reprojection_px: distance from
    a pair's projection at which a third view supports it; outlier_px: a view off by more than this is
    dropped and the point re-solved (if enough cameras remain); max_residual_px: points with a larger RMS
    reprojection error are rejected; iterations: Gauss-Newton steps (after the linear solution one step
    already reaches the optimum to 1e-7 mm on the synthetic captures); passes: correspondence passes (the
    detections left unused by one are matched again); two_camera_gate: blobs left over that pair
    unambiguously between two cameras become a point where it bridges a one-frame hole of a point of
    ``min_cameras`` within this distance (metres) in the previous or next frame (0: never);
    labelled_min_cameras: cameras a labelled point needs;
    max_spline_gap: longest gap (frames) filled by a cubic spline; max_rigid_gap: longest gap filled from
    the other markers of its segment (0: the gap filler's default); fill_gaps: fill gaps at all;
    smoothing: temporal smoothing of the labelled trajectories before gap filling
    (`mocap.reconstruct.smoothing`): "gcv" (each run of measured samples and axis with the level chosen
    by generalised cross-validation), "cutoff" (one fixed cutoff, ``smoothing_cutoff_hz``) or "none";
    smoothing_order: difference order of the penalty (4, measured best on walk and jumping-jacks; 3:
    Woltring's quintic; 2: a cubic spline's);
    smoothing_min_run: runs shorter than this (frames) are left unsmoothed;
    max_frames: the most frames (last frame index + 1) accepted, and max_detections_per_frame the most
    detections in one frame (all cameras): both are checked before anything is allocated, so a lying
    frame index (10^12) fails at once instead of allocating terabytes."""

    min_cameras: int = 3
    epipolar_px: float = 2.0
    reprojection_px: float = 2.0
    outlier_px: float = 1.0
    max_residual_px: float = 1.5
    iterations: int = 1
    passes: int = 2
    two_camera_gate: float = 0.05
    labelled_min_cameras: int = 2
    max_spline_gap: int = 10
    max_rigid_gap: int = 0
    fill_gaps: bool = True
    smoothing: str = "gcv"
    smoothing_cutoff_hz: float = 15.0
    smoothing_order: int = 4
    smoothing_min_run: int = 10
    max_frames: int = 10_000_000
    max_detections_per_frame: int = 10_000

    def validate(self) -> None:
        if not 2 <= self.min_cameras <= 64:
            raise UsageError(f"min_cameras must be between 2 and 64, not {self.min_cameras}")
        if not 2 <= self.labelled_min_cameras <= 64:
            raise UsageError("labelled_min_cameras must be between 2 and 64, not "
                             f"{self.labelled_min_cameras}")
        for name in ("epipolar_px", "reprojection_px", "outlier_px", "max_residual_px"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 < v < 1e6):
                raise UsageError(f"{name} must be a positive number of pixels, not {v!r}")
        if not 0 <= self.iterations <= 50:
            raise UsageError(f"iterations must be between 0 and 50, not {self.iterations}")
        if not (isinstance(self.two_camera_gate, int | float) and 0 <= self.two_camera_gate <= 1):
            raise UsageError(f"two_camera_gate must be between 0 and 1 metre, not {self.two_camera_gate!r}")
        if not 1 <= self.passes <= 10:
            raise UsageError(f"passes must be between 1 and 10, not {self.passes}")
        if self.max_spline_gap < 0:
            raise UsageError(f"max_spline_gap must be >= 0 frames, not {self.max_spline_gap}")
        if self.max_rigid_gap < 0:
            raise UsageError(f"max_rigid_gap must be >= 0 frames, not {self.max_rigid_gap}")
        if self.smoothing not in SMOOTHING:
            raise UsageError(f"smoothing must be one of {', '.join(SMOOTHING)}, not {self.smoothing!r}")
        if not (isinstance(self.smoothing_cutoff_hz, int | float) and 0 < self.smoothing_cutoff_hz < 1e6):
            raise UsageError(f"smoothing_cutoff_hz must be a positive frequency (Hz), not "
                             f"{self.smoothing_cutoff_hz!r}")
        if not 1 <= self.smoothing_order <= 4:
            raise UsageError(f"smoothing_order must be between 1 and 4, not {self.smoothing_order}")
        if not 3 <= self.smoothing_min_run <= 1_000_000:
            raise UsageError(f"smoothing_min_run must be at least 3 frames, not {self.smoothing_min_run}")
        for name in ("max_frames", "max_detections_per_frame"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise UsageError(f"{name} must be a whole number >= 1, not {v!r}")

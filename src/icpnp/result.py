"""The outcome of a calibration: the extrinsic and everything needed to judge it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.geometry import quat_xyzw_from_T
from icpnp.quality import ObservationReport, Uncertainty

FloatArray = NDArray[np.float64]


@dataclass
class CalibrationResult:
    """A calibration and its diagnostics.

    Attributes:
        T_cam_lidar: (4, 4) the estimate: p_cam = T_cam_lidar @ p_lidar.
        method: the method that produced it (default, closest, closest-affine).
        converged: the final solve stopped because the estimate stopped moving.
        iterations: iterations of the final solve.
        history: one record per iteration of the final solve (``cost`` and, for the paper's
            methods, ``cost_px``: the mean distance of the projected points to the mask).
        observations: per (frame, object) residuals under the estimate.
        uncertainty: standard deviations and correlations (see :class:`~icpnp.quality.Uncertainty`).
        T_init: (4, 4) the initial guess the run started from (user's, or the mounting).
        start: how the start was chosen ("given", or "auto" with the number of hypotheses).
        warnings: plain-language problems found in the data or the result.
        quality_ok: False when the result failed its own quality check (see ``quality_reasons``).
        timings_s: seconds per stage.
    """

    T_cam_lidar: FloatArray
    method: str
    converged: bool
    iterations: int
    history: list[dict[str, float]]
    observations: list[ObservationReport]
    uncertainty: Uncertainty
    T_init: FloatArray
    start: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    quality_ok: bool = True
    quality_reasons: list[str] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)
    checks: list[dict[str, Any]] = field(default_factory=list)
    """Every check that fired (:class:`icpnp.checks.Check` as dicts: code, level, message)."""
    extraction: dict[str, Any] = field(default_factory=dict)
    """Summary of the object extraction (when the points came from whole scans)."""
    object_indices: dict[tuple[str, str], NDArray[np.int64]] = field(default_factory=dict)
    """(frame, object) -> indices of the object's points in the frame's scan (extraction only)."""

    @property
    def verdict(self) -> str:
        """``PASS`` (use it), ``WARN`` (usable, read the warnings) or ``FAIL`` (do not use it)."""
        if not self.quality_ok:
            return "FAIL"
        return "WARN" if self.warnings else "PASS"

    @property
    def verdict_reasons(self) -> list[str]:
        """Why the verdict is not PASS: the failed checks, then the warnings."""
        return list(self.quality_reasons) + list(self.warnings)

    @property
    def mean_iou(self) -> float:
        return float(np.mean([o.iou for o in self.observations])) if self.observations else 0.0

    def summary(self) -> dict[str, Any]:
        """The short status block written into extrinsic.yaml."""
        u = self.uncertainty
        return {
            "method": self.method,
            "converged": self.converged,
            "verdict": self.verdict,
            "verdict_reasons": self.verdict_reasons,
            "mean_iou": round(self.mean_iou, 4),
            "sigma_rpy_deg": [round(v, 4) for v in u.sigma_rpy_deg],
            "sigma_xyz_m": [round(v, 5) for v in u.sigma_xyz_m],
            "warnings": list(self.warnings),
        }

    def to_dict(self) -> dict[str, Any]:
        """Everything, as plain Python (report.json)."""
        return {
            "T_cam_lidar": self.T_cam_lidar.tolist(),
            "quaternion_xyzw": quat_xyzw_from_T(self.T_cam_lidar).tolist(),
            "translation": self.T_cam_lidar[:3, 3].tolist(),
            "method": self.method,
            "converged": self.converged,
            "iterations": self.iterations,
            "history": self.history,
            "observations": [o.as_dict() for o in self.observations],
            "mean_iou": self.mean_iou,
            "uncertainty": self.uncertainty.as_dict(),
            "T_init": self.T_init.tolist(),
            "start": self.start,
            "warnings": self.warnings,
            "verdict": self.verdict,
            "quality": {"ok": self.quality_ok, "reasons": self.quality_reasons},
            "checks": self.checks,
            "timings_s": self.timings_s,
            "extraction": self.extraction,
        }

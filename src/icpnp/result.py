"""The outcome of a calibration: the extrinsic and everything needed to judge it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.geometry import quat_xyzw_from_T
from icpnp.quality.covariance import Uncertainty
from icpnp.quality.reports import ObservationReport
from icpnp.verdict import FAIL, INFO, WARN, Check, Verdict, verdict_of

FloatArray = NDArray[np.float64]


@dataclass
class CalibrationResult:
    """A calibration and its diagnostics. Every consumer (CLI, extrinsic.yaml, report.json,
    report.html, batch tables) reads this one object; its verdict comes from ``checks`` only.

    Attributes:
        T_cam_lidar: (4, 4) the estimate: p_cam = T_cam_lidar @ p_lidar.
        method: the method that produced it (see :data:`icpnp.methods.METHODS`).
        converged: the final solve stopped because the estimate stopped moving.
        iterations: iterations of the final solve.
        history: one record per iteration of the final solve (``cost`` and, for the paper's
            methods, ``cost_px``: the mean distance of the projected points to the mask).
        observations: per (frame, object) residuals under the estimate.
        uncertainty: standard deviations and correlations (see
            :class:`~icpnp.quality.covariance.Uncertainty`).
        T_init: (4, 4) the initial guess the run started from (user's, or the mounting).
        start: how the start was chosen ("given", or "auto" with the number of hypotheses).
        checks: every finding about the data, the extraction and the result
            (:class:`~icpnp.verdict.Check`); the verdict is theirs.
        timings_s: seconds per stage.
        extraction: summary of the object extraction (when the points came from whole scans).
        object_indices: (frame, object) -> indices of the object's points in the frame's scan.
        mask_dilation_px: the outline offset shared by every mask, estimated with the
            extrinsic (masks drawn too wide: positive), pixels; None when not estimated.
        scene: what the scene stage did (:meth:`icpnp.scene.SceneOutcome.summary`, with the
            object-only result it started from); empty when it did not run.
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
    checks: list[Check] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)
    extraction: dict[str, Any] = field(default_factory=dict)
    object_indices: dict[tuple[str, str], NDArray[np.int64]] = field(default_factory=dict)
    mask_dilation_px: float | None = None
    scene: dict[str, Any] = field(default_factory=dict)

    def _messages(self, level: str) -> list[str]:
        return [c.message for c in self.checks if c.level == level]

    @property
    def verdict(self) -> Verdict:
        """``PASS`` (use it), ``WARN`` (usable, read the warnings) or ``FAIL`` (do not use it)."""
        return verdict_of(self.checks)

    @property
    def quality_ok(self) -> bool:
        """No check failed."""
        return self.verdict != "FAIL"

    @property
    def quality_reasons(self) -> list[str]:
        """The messages of the failed checks."""
        return self._messages(FAIL)

    @property
    def warnings(self) -> list[str]:
        """The messages of the warnings."""
        return self._messages(WARN)

    @property
    def notes(self) -> list[str]:
        """The messages of the info checks (they do not change the verdict)."""
        return self._messages(INFO)

    @property
    def verdict_reasons(self) -> list[str]:
        """Why the verdict is not PASS: the failed checks, then the warnings."""
        return self.quality_reasons + self.warnings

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
            "checks": [c.code for c in self.checks if c.level != INFO],
            "mean_iou": round(self.mean_iou, 4),
            "sigma_rpy_deg": [round(v, 4) for v in u.sigma_rpy_deg],
            "sigma_xyz_m": [round(v, 5) for v in u.sigma_xyz_m],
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
            "mask_dilation_px": self.mask_dilation_px,
            "T_init": self.T_init.tolist(),
            "start": self.start,
            "verdict": self.verdict,
            "verdict_reasons": self.verdict_reasons,
            "checks": [c.as_dict() for c in self.checks],
            "warnings": self.warnings,
            "quality": {"ok": self.quality_ok, "reasons": self.quality_reasons},
            "timings_s": self.timings_s,
            "extraction": self.extraction,
            "scene": self.scene,
        }

"""How far to trust an estimate: per-observation residuals, covariance, bootstrap, checks.

Everything here evaluates a finished estimate; nothing feeds back into the solve. The verdict
comes from :mod:`icpnp.quality.checks` only.
"""

from __future__ import annotations

from icpnp.quality.bootstrap import bootstrap_spread
from icpnp.quality.checks import (
    bootstrap_check,
    data_checks,
    geometry_warnings,
    minimum_check,
    model_error_checks,
    result_checks,
    start_checks,
)
from icpnp.quality.covariance import (
    AXIS_NAMES,
    UNDETERMINED_VARIANCE,
    ModelErrorPrior,
    Uncertainty,
    error_lidar_axes,
    model_error_prior,
    uncertainty,
)
from icpnp.quality.reports import ObservationReport, observation_report

__all__ = [
    "AXIS_NAMES",
    "UNDETERMINED_VARIANCE",
    "ModelErrorPrior",
    "ObservationReport",
    "Uncertainty",
    "bootstrap_check",
    "bootstrap_spread",
    "data_checks",
    "error_lidar_axes",
    "geometry_warnings",
    "minimum_check",
    "model_error_checks",
    "model_error_prior",
    "observation_report",
    "result_checks",
    "start_checks",
    "uncertainty",
]

"""Residual terms with ``linearize(T) -> (r, J)`` and the problems they make.

A new kind of evidence (box sides, scene edges, intensity) is one new term module: a class with
``kind``, ``in_covariance`` and ``linearize``, added to the problem that uses it.
"""

from __future__ import annotations

from icpnp.residuals.base import (
    COVERAGE,
    EDGE,
    INTERIOR,
    INVALID_RESIDUAL,
    MISS,
    Rows,
    Term,
    chain_pose,
    pose_jacobian,
)
from icpnp.residuals.coverage import CoverageTerm
from icpnp.residuals.edge import EdgeGeometry, EdgeTerm, edge_sampling_px
from icpnp.residuals.hinge import InteriorTerm, MissTerm
from icpnp.residuals.problem import Linearization, Problem, SilhouetteModel

__all__ = [
    "COVERAGE",
    "EDGE",
    "INTERIOR",
    "INVALID_RESIDUAL",
    "MISS",
    "CoverageTerm",
    "EdgeGeometry",
    "EdgeTerm",
    "InteriorTerm",
    "Linearization",
    "MissTerm",
    "Problem",
    "Rows",
    "SilhouetteModel",
    "Term",
    "chain_pose",
    "edge_sampling_px",
    "pose_jacobian",
]

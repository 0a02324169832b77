"""The calibration methods, by the name ``--method`` accepts (:data:`METHODS`).

Each method maps observations, a camera and start hypotheses to a
:class:`~icpnp.methods.trace.MethodTrace`. A new method is one module with such a function and one
entry here.

- ``default``: icpnp's silhouette alignment (:mod:`icpnp.methods.default`);
- ``closest`` / ``closest-affine``: the paper's Algorithm 1 (:mod:`icpnp.methods.closest`);
- ``keypoints``: the paper's Sec. 3.2 (:mod:`icpnp.methods.keypoints`).

The paper's methods start from one estimate: the hypothesis with the lowest Closest cost (with
``start: given``, the initial guess itself).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import CalibrationConfig
from icpnp.methods.closest import closest_cost, solve_closest
from icpnp.methods.default import solve_default
from icpnp.methods.keypoints import solve_keypoints
from icpnp.methods.trace import MethodTrace
from icpnp.observations import Observation

FloatArray = NDArray[np.float64]
Solve = Callable[[list[Observation], Camera, list[FloatArray], CalibrationConfig], MethodTrace]


@dataclass(frozen=True)
class Method:
    """A calibration method.

    Attributes:
        name: what ``--method`` accepts. solve: the method (see the module docstring).
        start: its default start, ``auto`` (object-bearing hypotheses) or ``given`` (exactly
            the initial guess, the paper's way).
        paper: one of the paper's methods: its result is checked against the default objective
            (the ``not-at-minimum`` check).
        description: one line for ``--help``.
    """

    name: str
    solve: Solve
    start: Literal["auto", "given"]
    paper: bool
    description: str


def _best_start(obs: list[Observation], camera: Camera, hypotheses: list[FloatArray]) -> FloatArray:
    return min(hypotheses, key=lambda T: closest_cost(obs, camera, T))


def _closest(affine: bool) -> Solve:
    def solve(
        obs: list[Observation], camera: Camera, hyp: list[FloatArray], cfg: CalibrationConfig
    ) -> MethodTrace:
        T0 = _best_start(obs, camera, hyp)
        return solve_closest(obs, camera, T0, cfg.solver, cfg.closest, affine=affine)

    return solve


def _keypoints(
    obs: list[Observation], camera: Camera, hyp: list[FloatArray], cfg: CalibrationConfig
) -> MethodTrace:
    return solve_keypoints(obs, camera, _best_start(obs, camera, hyp), cfg.keypoints)


METHODS: dict[str, Method] = {
    "default": Method(
        "default",
        solve_default,
        "auto",
        False,
        "icpnp's two-sided silhouette alignment, from object-bearing hypotheses",
    ),
    "closest": Method(
        "closest", _closest(False), "given", True, "the paper's Closest iterations (PnP)"
    ),
    "closest-affine": Method(
        "closest-affine",
        _closest(True),
        "given",
        True,
        "the paper's Closest after the eq. (5) affine pre-alignment",
    ),
    "keypoints": Method(
        "keypoints", _keypoints, "given", True, "the paper's keypoint matches (Sec. 3.2)"
    ),
}
"""Registered methods, by name."""

__all__ = ["METHODS", "Method", "MethodTrace"]

"""What every method returns: the estimate and the iterations that led to it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass
class MethodTrace:
    """A method's outcome.

    Attributes:
        T_cam_lidar: (4, 4) the estimate (the start when the method could not move).
        converged: the method stopped because the estimate stopped moving.
        iterations: iterations of its final solve.
        history: one record per iteration (``cost``; the paper's methods also ``cost_px``: the
            mean distance of the projected points to the mask, and ``pairs``).
        message: why it stopped when it did not converge (empty otherwise); it starts with
            "no convergence in" when the method ran out of iterations, anything else means it
            gave up (no matches, PnP failed, nothing projects).
        mask_dilation_px: the outline offset shared by every mask that the method estimated
            with the extrinsic (masks drawn too wide: positive), pixels; None when it did not.
    """

    T_cam_lidar: FloatArray
    converged: bool = False
    iterations: int = 0
    history: list[dict[str, float]] = field(default_factory=list)
    message: str = ""
    mask_dilation_px: float | None = None

    @property
    def gave_up(self) -> bool:
        """The method stopped before its iteration limit without converging."""
        return not self.converged and not self.message.startswith("no convergence in")

"""Object extraction from whole scans: in-view cut, ground, clusters, motion, association.

:func:`extract_objects` finds, for every (frame, mask) of a dataset, the lidar points of the
masked object (the paper's Sec. 3.4), without trusting the initial guess beyond its margin;
:func:`refine_with_extrinsic` re-selects them once a calibration exists.
"""

from __future__ import annotations

from icpnp.objects.extract import (
    Extraction,
    FrameSegmentation,
    extract_objects,
    mask_solid_angle,
    mask_summary,
    segment_frame,
)
from icpnp.objects.refine import refine_with_extrinsic

__all__ = [
    "Extraction",
    "FrameSegmentation",
    "extract_objects",
    "mask_solid_angle",
    "mask_summary",
    "refine_with_extrinsic",
    "segment_frame",
]

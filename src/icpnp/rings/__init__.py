"""Scan lines of a spinning lidar recovered from a cloud that has no ring field.

A spinning lidar's points lie on scan lines, one per laser: the silhouette's "last hit / first
miss along a scan line" (:mod:`icpnp.silhouette`) needs to know which line each point is on.
KITTI's and KITTI-360's ``.bin`` scans, unorganised PCDs and cropped clouds do not say. Two cues
recover it, in this order:

1. **The point order.** KITTI's HDL-64E scans are stored laser by laser (measured on the raw,
   odometry, object and KITTI-360 samples): each laser's points run once around in azimuth, all
   lasers starting at the same azimuth (the *seam*, straight ahead for KITTI), then the next
   laser follows. A new line starts wherever the azimuth, moving on, passes the seam. Cropped
   clouds (mmdetection3d's camera-view crop) keep that order. This gives the laser identity
   exactly, also where elevations are blurred (KITTI odometry's scans were motion compensated,
   which moves near points by up to one line spacing in elevation).
2. **Clustering of elevation angles**, for clouds in any other order. The HDL-64E's lasers do not
   sit at the lidar origin: each fires from ~0.15-0.25 m above it, so the elevation seen from the
   origin of one laser's points changes with range (by 2.6 degrees between 5 m and infinity, five
   line spacings). A line is therefore modelled as a cone from its own origin height ``h``:
   ``z = h + rho tan(e)`` (rho = horizontal range), its elevation ``e`` is fixed. Heights are
   estimated per band of elevation (the HDL-64E's two laser blocks differ), then the elevation
   histogram's peaks are the lines (spacing need not be uniform) and each point goes to the line
   whose cone passes closest.

Either way each line gets its ``(e, h)`` from a least-squares fit of its points, and a point whose
elevation is far from its line's cone is left unassigned (-1). Everything is vectorised numpy.
Readers of such scans add the result as a ``ring`` field
(:func:`icpnp.dataset.readers.scanlines.with_scan_lines`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icpnp.rings.elevation import _lines_from_elevation
from icpnp.rings.lines import (
    MAX_LINES,
    MIN_LINES,
    MIN_POINTS,
    ScanLines,
    fit_lines,
    gaps_to_neighbours,
    line_elevation,
    line_spread,
    nearest_line,
)
from icpnp.rings.order import _lines_from_order

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def recover_scan_lines(points: FloatArray) -> ScanLines | None:
    """Scan line of every point of a whole or cropped scan (see the module docstring).

    Args:
        points: (N, 3) the scan in the lidar frame (metres), in the order it was stored.
    Returns:
        The lines, or None when the cloud shows no scan-line structure (too few points, fewer
        than :data:`MIN_LINES` lines).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    rho = np.hypot(p[:, 0], p[:, 1])
    ok = rho > 1e-6
    if ok.sum() < MIN_POINTS:
        return None
    found = _lines_from_order(p, rho, ok)
    if found is None:
        found = _lines_from_elevation(p, rho, ok)
    if found is None or not (MIN_LINES <= found.n_lines <= MAX_LINES):
        return None
    return found


__all__ = [
    "ScanLines",
    "fit_lines",
    "gaps_to_neighbours",
    "line_elevation",
    "line_spread",
    "nearest_line",
    "recover_scan_lines",
]

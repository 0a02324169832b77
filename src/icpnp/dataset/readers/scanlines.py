"""A ``ring`` field for scans stored without one (KITTI's and KITTI-360's ``.bin`` files)."""

from __future__ import annotations

import numpy as np

from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.rings import nearest_line, recover_scan_lines


def with_scan_lines(cloud: PointCloud) -> PointCloud:
    """The cloud with a ``ring`` field (uint16, 0 = the lowest scan line) recovered by
    :func:`icpnp.rings.recover_scan_lines` from the point order or the elevations; the cloud
    itself when it has a ring field or shows no scan lines.

    Points the recovery leaves unassigned get the nearest line by elevation, so that every point
    has a ring (a ring field has no "unknown" value).
    """
    if cloud.field("ring") is not None:
        return cloud
    lines = recover_scan_lines(cloud.points)
    if lines is None:
        return cloud
    ring = lines.ring.copy()
    missing = ring < 0
    if missing.any():
        ring[missing] = nearest_line(cloud.points[missing], lines.elevation_rad, lines.height_m)
    fields = dict(cloud.fields)
    fields["ring"] = ring.astype(np.uint16)
    return PointCloud(cloud.points, fields)

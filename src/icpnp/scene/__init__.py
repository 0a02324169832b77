"""Scene refinement: every scan's depth edges against its image's edges, after the objects.

:mod:`~icpnp.scene.edges` finds the depth edges of a scan, :mod:`~icpnp.scene.image` the image's
oriented edge tables, :mod:`~icpnp.scene.refine` runs the stage (the term itself is
:mod:`icpnp.residuals.scene`).
"""

from __future__ import annotations

from icpnp.scene.edges import DepthEdges, depth_edges
from icpnp.scene.image import ImageEdges, image_edges
from icpnp.scene.refine import SceneOutcome, refine_scene

__all__ = ["DepthEdges", "ImageEdges", "SceneOutcome", "depth_edges", "image_edges", "refine_scene"]

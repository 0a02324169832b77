"""Rigs: one lidar and several cameras, calibrated in one run (no I/O).

:func:`calibrate_rig` first calibrates every camera alone, from its own observations
(:func:`icpnp.calibrate.calibrate_observed`). Known camera-to-camera extrinsics
(:class:`CameraLink`: a stereo pair's factory calibration, a rig's CAD) then tie cameras together
in one joint solve (:func:`solve_joint`):

- the parameters are every linked camera's T_cam_lidar;
- the cost is the sum of each camera's default objective (its own observations only, the fine
  robust kernel) plus each link's Gaussian prior on the relative pose
  ``T_to_from = T_to_lidar @ inv(T_from_lidar)``, in the link's sigmas;
- the start is the best, by that cost, of the cameras' own results and of every own result
  carried to the other cameras through the links (a weak camera's own result may be a wrong
  minimum: a strong camera's result and the link bring it to the right one).

A camera with no usable observation of its own gets its extrinsic from a linked camera and the
link (it is judged on that). Cameras without a link keep their own results: every extrinsic is
to the one lidar, so they are still one rig.

Each camera's result is judged by its own checks at the joint estimate
(:func:`icpnp.calibrate.assess`), with the rig's uncertainty: the camera's own information plus
the links' and the other cameras' (:func:`fuse_covariances`), and the rig checks:
``link-strained`` (the joint result departs from a link by more than
``rig.max_link_strain`` sigmas: the link is wrong, or the cameras' observations disagree with it)
and ``own-disagrees`` (the camera alone gives a different extrinsic than the rig, beyond
``rig.max_own_disagreement`` sigmas).
"""

from __future__ import annotations

from icpnp.dataset.links import CameraLink
from icpnp.rig.calibrate import RigResult, calibrate_rig
from icpnp.rig.joint import (
    JointSolution,
    Member,
    fuse_covariances,
    link_groups,
    link_jacobian,
    propagate,
    solve_joint,
)

__all__ = [
    "CameraLink",
    "JointSolution",
    "Member",
    "RigResult",
    "calibrate_rig",
    "fuse_covariances",
    "link_groups",
    "link_jacobian",
    "propagate",
    "solve_joint",
]

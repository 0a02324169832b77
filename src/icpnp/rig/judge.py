"""Judging a camera in a rig: its own checks at the joint estimate, the rig's sigmas and the
rig checks (see :mod:`icpnp.rig`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from icpnp.config import CalibrationConfig
from icpnp.dataset.links import CameraLink
from icpnp.geometry import invert_T, pose_error
from icpnp.quality.checks import geometry_warnings
from icpnp.quality.covariance import Uncertainty
from icpnp.result import CalibrationResult
from icpnp.rig.joint import JointSolution
from icpnp.verdict import FAIL, INFO, WARN, Check

FloatArray = NDArray[np.float64]

CARRIED_CHECKS = ("bootstrap-disagrees",)
"""Checks of a camera's own run that the judging at the joint estimate does not redo (the
bootstrap ran on the camera's own estimate): kept in its rig result."""


def _with_rig(
    result: CalibrationResult,
    base: CalibrationResult,
    own: CalibrationResult,
    unc: Uncertainty,
    rig_checks: list[Check],
    joint: JointSolution,
    cfg: CalibrationConfig,
) -> CalibrationResult:
    """A camera's judged result with the rig's uncertainty and checks."""
    own_level = [c for c in result.checks if c.code not in ("undetermined", "weak-geometry")]
    result.checks = (
        [c for c in base.checks if c.level == INFO or c.code in CARRIED_CHECKS]
        + own_level
        + _determination_checks(unc, cfg)
        + rig_checks
    )
    result.uncertainty = unc
    result.start = {**own.start, "rig": joint.start["chosen"]}
    result.extraction, result.object_indices = base.extraction, base.object_indices
    result.timings_s = dict(base.timings_s)
    return result


def _rig_only(
    name: str,
    T: FloatArray,
    joint: JointSolution,
    unc: Uncertainty,
    links: list[CameraLink],
    errors: dict[str, str],
    cfg: CalibrationConfig,
    method: str,
) -> CalibrationResult:
    """A camera without any observation of its own: the links carry another camera's result."""
    why = errors.get(name, "no observation")
    carried = [k.from_ if k.to == name else k.to for k in links if name in (k.to, k.from_)]
    checks = [
        Check(
            "rig-only",
            WARN,
            f"{name}: no observation of its own ({why}): its extrinsic is camera "
            f"{', '.join(carried)}'s through the known link, and as good as that link",
        ),
        *_determination_checks(unc, cfg),
    ]
    return CalibrationResult(
        T, method, joint.converged, joint.iterations, [], [], unc, T, {"mode": "rig"}, checks
    )


def _determination_checks(unc: Uncertainty, cfg: CalibrationConfig) -> list[Check]:
    """``undetermined`` / ``weak-geometry`` on the rig's uncertainty (see quality.checks)."""
    q = cfg.quality
    rot = float(np.max(np.nan_to_num(np.asarray(unc.sigma_rpy_deg, float), nan=np.inf)))
    trans = float(np.max(np.nan_to_num(np.asarray(unc.sigma_cam_xyz_m, float), nan=np.inf)))
    if rot > q.fail_sigma_rotation_deg or trans > q.fail_sigma_translation_m:
        return [
            Check(
                "undetermined",
                FAIL,
                f"the rig does not determine this camera's extrinsic: sigma up to {rot:.1f} deg "
                f"and {100 * trans:.0f} cm (limits {q.fail_sigma_rotation_deg:.1f} deg, "
                f"{100 * q.fail_sigma_translation_m:.0f} cm)",
            )
        ]
    return [Check("weak-geometry", WARN, w) for w in geometry_warnings(unc, q)]


def _strain(link: CameraLink, joint: JointSolution) -> float:
    """How far the joint result departs from a link, in the link's sigmas (largest axis)."""
    T = joint.T_cam_lidar
    return float(np.abs(link.residual(T[link.to], T[link.from_])).max())


def _link_checks(
    name: str,
    links: list[CameraLink],
    strain: dict[str, float],
    joint: JointSolution,
    cfg: CalibrationConfig,
) -> list[Check]:
    """Each link of this camera (both of its cameras are told): how far the rig departs from
    it; WARN beyond ``rig.max_link_strain`` sigmas, FAIL beyond ``rig.fail_link_strain``."""
    out = []
    for link in links:
        if name not in (link.to, link.from_):
            continue
        e = link.error(joint.T_cam_lidar[link.to], joint.T_cam_lidar[link.from_])
        k = strain[link.label]
        text = (
            f"link {link.label}: the rig's result departs from it by "
            f"{np.degrees(np.linalg.norm(e[:3])):.3f} deg / {100 * np.linalg.norm(e[3:]):.2f} cm "
            f"({k:.1f} of its sigmas)"
        )
        if k > cfg.rig.fail_link_strain:
            out.append(
                Check(
                    "link-strained",
                    FAIL,
                    text + ": the cameras' observations contradict the link (a wrong link, or a "
                    "camera that moved since it was measured): neither camera can be trusted",
                )
            )
        elif k > cfg.rig.max_link_strain:
            out.append(
                Check(
                    "link-strained",
                    WARN,
                    text + ": the cameras' observations strain the link (left out of the "
                    "rig's sigmas; check the link and the masks)",
                )
            )
        else:
            out.append(Check("rig-link", INFO, text))
    return out


def _own_check(
    name: str,
    T: FloatArray,
    own: CalibrationResult,
    cov_own: FloatArray,
    cov_rig: FloatArray,
    unc: Uncertainty,
    cfg: CalibrationConfig,
) -> list[Check]:
    """The camera alone against the rig: WARN when they differ beyond their sigmas and beyond
    3 of the rig's sigmas (the sigmas of two cameras' fusion count shared model errors, a
    segmenter's common habit, as independent)."""
    d = pose_error(own.T_cam_lidar, T)
    # the two estimates share this camera's data: their difference's covariance is about the
    # own one minus the rig's (the rig's is the more certain)
    delta = _left_difference(own.T_cam_lidar, T)
    try:
        m2 = float(delta @ np.linalg.solve(cov_own - cov_rig + 1e-12 * np.eye(6), delta))
    except np.linalg.LinAlgError:
        m2 = float("inf")
    sig = float(np.sqrt(max(m2, 0.0)))
    far = d.rotation_deg > 3 * max(unc.sigma_rpy_deg) or d.translation_m > 3 * max(unc.sigma_xyz_m)
    bad = sig > cfg.rig.max_own_disagreement and far and own.verdict != "FAIL"
    text = (
        f"{name} alone: {d.rotation_deg:.3f} deg / {100 * d.translation_m:.2f} cm from the "
        f"rig's result ({sig:.1f} sigmas)"
    )
    if bad:
        text += ": its own observations and the rig disagree (check the links and the masks)"
    return [Check("own-disagrees" if bad else "rig-own", WARN if bad else INFO, text)]


def _left_difference(T_a: FloatArray, T_b: FloatArray) -> FloatArray:
    """(6,) the left perturbation that takes T_b to T_a (rotation vector, then translation)."""
    D = T_a @ invert_T(T_b)
    return np.r_[Rotation.from_matrix(D[:3, :3]).as_rotvec(), T_a[:3, 3] - D[:3, :3] @ T_b[:3, 3]]

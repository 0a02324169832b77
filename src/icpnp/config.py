"""Configuration: one frozen dataclass per section, every threshold named and documented.

Configs load from plain mappings (YAML files) and reject unknown keys, so a typo never silently
falls back to a default. ``CalibrationConfig.to_dict()`` is what a run writes next to its result.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from typing import Any, TypeVar

from icpnp.errors import ConfigError

C = TypeVar("C")


@dataclass(frozen=True)
class SolverConfig:
    """The ICPnP iterations (all methods) and the default method's silhouette objective."""

    max_iterations: int = 60
    """Iteration limit of each solve (PnP rounds for the paper's methods, LM steps for default)."""
    tol_rotation_deg: float = 1e-4
    """Converged when an iteration rotates the estimate by less than this..."""
    tol_translation_m: float = 1e-5
    """...and moves it by less than this."""
    mask_sigma_px: float = 1.0
    """Expected mask outline error (segmentation noise), pixels: the scale of every residual."""
    huber_k: float = 2.0
    """Scale of the robust losses, in units of each residual's sigma."""
    fine_loss: str = "cauchy"
    """Robust loss of the final refinement: cauchy (redescending) or huber. The coarse stage
    always uses huber (convex far from the answer)."""
    top_edge_weight: float = 1.0
    """Relative weight of top-of-column edges (coarse: ring spacing) versus left/right edges."""
    bottom_edges: bool = False
    """Use the lowest return of each column as an edge too. Off: where an object stands on the
    ground, its outline meets the ground behind its lowest return (measured: 3-4 px off on the
    simulated robot), and ground removal takes an object's lowest returns."""
    interior_weight: float = 1.0
    """Weight of the 'object points project inside the mask' hinge term."""
    max_interior_points: int = 1500
    """The hinge uses at most this many of an observation's points (an even subsample)."""
    miss_weight: float = 1.0
    """Weight of the 'first ray past each edge projects outside the mask' hinge term."""
    midpoint_weight: float = 1.0
    """Weight of the least-squares 'half-way ray lies on the outline' term."""
    coverage_weight: float = 1.0
    """Weight of the coarse stage's 'mask outline is covered by the projection' term."""
    coarse_iterations: int = 25
    """LM steps of the coarse stage run from every initial hypothesis."""
    refine_top_k: int = 3
    """How many of the best coarse hypotheses are refined to convergence."""
    roll_hypotheses: int = 8
    """Rotations about the mean object bearing tried as starts (covers one-bearing ambiguity)."""
    pnp: str = "iterative"
    """PnP solver of the paper's methods: iterative (LM seeded with the previous pose), sqpnp,
    or ransac (iterative inside RANSAC, for outliers)."""
    ransac_reprojection_px: float = 8.0
    """RANSAC inlier threshold, pixels (pnp = ransac, and the keypoint method's PnP)."""
    keypoint_detector: str = "sift"
    """Keypoint method (Sec. 3.2): feature detector near the answer, sift, asift (SIFT on
    simulated affine tilts, ~10x slower) or orb. AKAZE is not in OpenCV 5's main modules."""
    keypoint_coarse_detector: str = "asift"
    """Detector until a step first moves the object's image by less than ``keypoint_pool_px``
    (asift finds the footprint rotated and foreshortened far from the answer); empty: always
    ``keypoint_detector``."""
    keypoint_upright: bool = True
    """Describe keypoints at orientation 0 (no rotation invariance): the corners of a silhouette
    look alike up to their orientation, so rotation-invariant descriptors pair the wrong ones."""
    keypoint_ratio: float = 0.8
    """Lowe's ratio test: keep a match when its descriptor distance is below this fraction of
    the second best's."""
    keypoint_cross_check: bool = True
    """Keep only mutual best matches (footprint -> mask and mask -> footprint)."""
    keypoint_blur_px: float = 1.5
    """Gaussian blur (sigma, pixels) of the footprint and the mask before detection: binary
    images have staircase outlines that would otherwise be detected as corners."""
    keypoint_shading: str = "none"
    """Footprint rendering: none (binary, like a mask) or depth (near cells bright)."""
    keypoint_affine_premap: bool = True
    """Map the footprint onto the mask with the paper's eq. (5) before detecting keypoints."""
    keypoint_lift: str = "ray"
    """3D point of a footprint keypoint: ray (its viewing ray at the depth of the nearest
    projected lidar point) or nearest (that lidar point, up to half a cell off)."""
    keypoint_ransac_px: float = 4.0
    """Inlier threshold of the 2D affine RANSAC on each observation's matches, pixels."""
    keypoint_min_inliers: int = 4
    """An observation's matches are used when at least this many fit its affine map."""
    keypoint_min_matches: int = 8
    """Fewest pairs over all observations (and PnP inliers) for a PnP step."""
    keypoint_pnp: str = "iterative"
    """PnP solver of the keypoint method (see ``pnp``). ransac re-selects its inliers every
    iteration, which keeps the estimate jittering by a pixel or two."""
    keypoint_max_iterations: int = 30
    """Iteration limit of the keypoint method (each renders and matches every observation)."""
    keypoint_pool_px: float = 5.0
    """Once a step moves the object's image by less than this (median over its points,
    pixels), the PnP steps pool the pairs of every iteration since (a larger step empties the
    pool): one iteration's keypoints alone jitter the estimate by a few pixels."""
    keypoint_tol_px: float = 0.3
    """The keypoint method has converged when a step moves the object's image by less than
    this (median over its points), pixels."""


@dataclass(frozen=True)
class QualityConfig:
    """Thresholds of the result's own quality check (exit code 1 when it fails)."""

    min_iou: float = 0.6
    """Smallest acceptable mean footprint-vs-mask IoU."""
    max_edge_rms_ratio: float = 2.0
    """Largest acceptable RMS of the silhouette edge residuals, in units of their expected
    error (lidar sampling gap and mask noise)."""
    max_init_deviation_deg: float = 100.0
    """The result may turn this far from the given initial guess or mounting; beyond, it is
    marked failed (a wrong mounting, or the object's points are not what the camera sees).
    Not checked with ``--mounting all``."""
    max_sigma_rotation_deg: float = 0.3
    """Geometry is 'weak' when a rotation axis's standard deviation exceeds this, degrees."""
    max_sigma_translation_m: float = 0.02
    """Geometry is 'weak' when a translation axis's standard deviation exceeds this, metres."""
    covariance_inflation: float = 1.5
    """Standard deviations from the Jacobian are multiplied by this: edge errors correlate more
    than the noise model says (mask noise along the outline, pixel staircases), and over repeated
    simulated noise the errors came out 1.3-1.9x the model's sigmas (benchmarks/uncertainty.py)."""
    min_points: int = 6
    """Fewest object points an observation needs to be used."""
    fail_sigma_rotation_deg: float = 3.0
    """FAIL (not just warn) when a rotation axis's standard deviation exceeds this, degrees:
    the data do not determine the rotation well enough to use."""
    fail_sigma_translation_m: float = 0.25
    """FAIL when a translation axis's standard deviation exceeds this, metres."""
    min_mask_height_px: float = 24.0
    """Data check: a mask smaller than this (its bounding box's shorter side) is 'small in the
    image': one pixel of outline error then turns the estimate by a lot."""
    min_object_rings: int = 4
    """Data check: an object crossed by fewer lidar rings is 'too far' for the lidar (its top
    and bottom outline are not sampled)."""
    min_depth_ratio: float = 1.15
    """Data check: 'all at one depth' when the farthest observation is less than this many times
    as far as the nearest (depth and focal-length-like errors couple)."""
    min_image_spread: float = 0.15
    """Data check: 'all in one image region' when the mask centres span less than this fraction
    of the image diagonal."""
    min_motion_m: float = 0.20
    """Data check: an object that moved less than this (its lidar centroid) between two frames
    gives the second frame almost nothing new."""
    min_observation_iou: float = 0.45
    """Data check: a single observation whose footprint-vs-mask IoU is below this has a mask that
    disagrees with the lidar object's shape (named in the warning)."""
    outlier_residual_factor: float = 2.5
    """Data check: an observation whose edge residual (in units of its expected error) exceeds
    this many times the median of all observations is an outlier (named in the warning)."""
    max_minimum_shift_sigma: float = 3.0
    """The paper's methods (closest, closest-affine, keypoints) WARN when refining their result
    with the default objective moves it by more than this many standard deviations on some
    axis (they stopped where their pairing is satisfied, not where the silhouettes fit), and
    FAIL when the move also exceeds ``max_sigma_rotation_deg`` / ``max_sigma_translation_m``."""
    bootstrap_samples: int = 20
    """Bootstrap over observations (resampled with replacement, re-solved from the estimate) that
    checks the reported uncertainty; 0 disables. Needs at least ``bootstrap_min_observations``."""
    bootstrap_min_observations: int = 3
    """Fewest observations for the bootstrap (with two, resamples are single views)."""
    bootstrap_disagreement: float = 3.0
    """Warn when the bootstrap spread exceeds the reported sigma by this factor on some axis
    (on good simulated data it reached 2.7x with 8 observations, 3.3x with 4)."""
    bootstrap_warn_min_observations: int = 5
    """The disagreement warning needs this many observations (fewer: the bootstrap's own
    spread is too uncertain to judge the sigmas by)."""


@dataclass(frozen=True)
class ExtractionConfig:
    """Finding each masked object's points in whole lidar scans (Sec. 3.4 of the paper)."""

    view_margin_deg: float = 80.0
    """In-view cut: keep points within the camera's half field of view plus this margin around
    the guessed optical axis (45 deg on each of roll, pitch and yaw, the paper's initial error,
    tilts the optical axis by up to 65 deg)."""
    min_range_m: float = 0.5
    """Points closer than this to the lidar are dropped (the robot itself)."""
    max_range_m: float = 80.0
    """Points farther than this are dropped."""
    ground_threshold_m: float = 0.10
    """Points closer than this to the local ground plane are ground."""
    ground_cell_m: float = 4.0
    """Size of the cells in which the ground height is re-estimated (slopes, bumps)."""
    ground_max_tilt_deg: float = 25.0
    """Largest angle between the ground normal and the lidar z axis."""
    regrow_height_m: float = 0.04
    """Near-ground points this high above the ground that touch an object are given back to it
    (wheels, feet)."""
    cluster_gap_m: float = 0.25
    """Neighbouring returns belong to one cluster when their ranges differ by less than this..."""
    cluster_gap_per_m: float = 0.04
    """...plus this fraction of their range."""
    fragment_gap_m: float = 0.4
    """A cluster at most a quarter the size of a bigger one within this distance joins it."""
    min_cluster_points: int = 12
    """Smallest cluster considered as an object."""
    max_cluster_size_m: float = 15.0
    """Largest object extent considered."""
    change_distance_m: float = 0.2
    """A point counts as moved when no point of another scan lies within this distance."""
    max_solid_angle_ratio: float = 3.0
    """A cluster can be a mask's object when their solid angles differ by at most this factor."""
    refine: bool = True
    """After a calibration that passes its quality check, re-select each object's points as those
    projecting into its mask (at the object's depth), and solve again from there."""
    refine_margin_px: float = 2.0
    """Mask dilation (for the object's own cluster) and erosion (for other points) when refining."""
    max_bearing_misfit_deg: float = 6.0
    """An association is accepted when every object's bearing fits the common rotation this well."""


@dataclass(frozen=True)
class CalibrationConfig:
    """Every section."""

    solver: SolverConfig = field(default_factory=SolverConfig)
    quality: QualityConfig = field(default_factory=QualityConfig)
    extraction: ExtractionConfig = field(default_factory=ExtractionConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> CalibrationConfig:
        return from_dict(cls, values or {})


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        return from_dict(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if tp is int and not float(value).is_integer():
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return tp(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected text, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        return value
    return value


def from_dict(cls: type[C], values: dict[str, Any], where: str = "config") -> C:
    """Instantiate a config dataclass from a mapping, rejecting unknown keys and wrong types."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: expected a mapping")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}"
        )
    kwargs = {k: _coerce(hints[k], v, f"{where}.{k}") for k, v in values.items()}
    return cls(**kwargs)

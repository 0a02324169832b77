"""The sections of a calibration's configuration (see :mod:`icpnp.config.loader` for the rules).

One section per component, each read by the code that uses it: ``solver`` (iteration limits of
every method), ``start`` (initial hypotheses), ``objective`` (the silhouette residuals and robust
losses), ``default`` (the default method's stages), ``closest`` (the paper's Closest methods),
``keypoints`` (the paper's keypoint method), ``quality`` (the checks and the uncertainty) and
``extraction`` (finding the objects in whole scans). Every threshold is a named, documented field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

from icpnp.config.loader import AT_LEAST_ONE, FRACTION, NON_NEGATIVE, POSITIVE, Range, Section

Loss = Literal["huber", "cauchy"]
PnPMethod = Literal["iterative", "sqpnp", "ransac"]
Detector = Literal["sift", "asift", "orb"]
PosFloat = Annotated[float, POSITIVE]
NonNegFloat = Annotated[float, NON_NEGATIVE]
Count = Annotated[int, AT_LEAST_ONE]
NonNegInt = Annotated[int, NON_NEGATIVE]


@dataclass(frozen=True)
class SolverConfig(Section):
    """Iteration limits and convergence tolerances shared by every method."""

    max_iterations: Count = 60
    """Iteration limit of each solve (PnP rounds for the paper's methods, LM steps for default)."""
    tol_rotation_deg: PosFloat = 1e-4
    """Converged when an iteration rotates the estimate by less than this..."""
    tol_translation_m: PosFloat = 1e-5
    """...and moves it by less than this."""


@dataclass(frozen=True)
class StartConfig(Section):
    """Initial hypotheses from the objects' bearings (``start: auto``)."""

    roll_hypotheses: Count = 8
    """Rotations about the mean object bearing tried as starts (covers one-bearing ambiguity)."""


@dataclass(frozen=True)
class ObjectiveConfig(Section):
    """The default objective: silhouette residual terms, their weights and robust losses. The
    uncertainty and the paper's methods' not-at-minimum check use it too."""

    mask_sigma_px: PosFloat = 1.0
    """Expected mask outline error (segmentation noise), pixels: the scale of every residual."""
    huber_k: PosFloat = 2.0
    """Scale of the robust losses, in units of each residual's sigma."""
    fine_loss: Loss = "cauchy"
    """Robust loss of the final refinement: cauchy (redescending) or huber. The coarse stage
    always uses huber (convex far from the answer)."""
    top_edge_weight: NonNegFloat = 1.0
    """Relative weight of top-of-column edges (coarse: ring spacing) versus left/right edges."""
    bottom_edges: bool = False
    """Use the lowest return of each column as an edge too. Off: where an object stands on the
    ground, its outline meets the ground behind its lowest return (measured: 3-4 px off on the
    simulated robot), and ground removal takes an object's lowest returns."""
    edge_weight: PosFloat = 1.0
    """Weight of the least-squares 'half-way ray lies on the outline' term."""
    interior_weight: NonNegFloat = 1.0
    """Weight of the 'object points project inside the mask' hinge term."""
    max_interior_points: Count = 1500
    """The hinge uses at most this many of an observation's points (an even subsample)."""
    miss_weight: NonNegFloat = 1.0
    """Weight of the 'first ray past each edge projects outside the mask' hinge term."""
    estimate_mask_dilation: bool = True
    """The default method's last stage also estimates one outline offset shared by every mask
    (a segmenter that draws outlines too wide or too narrow), with ``mask_dilation_prior_px``
    as its prior; the paper's methods do not (their sigmas allow for it instead)."""
    mask_dilation_prior_px: PosFloat = 1.5
    """Prior standard deviation of that shared outline offset, pixels (also what the sigmas
    allow for when it is not estimated)."""
    coverage_weight: NonNegFloat = 1.0
    """Weight of the coarse stage's 'mask outline is covered by the projection' term."""
    box_sigma_px: PosFloat = 3.0
    """Expected error of a 2D box's side (a detector's or a labeller's), pixels: with the lidar
    sampling error, the scale of the box term's rows."""
    box_weight: PosFloat = 1.0
    """Weight of the 'silhouette extremes lie on the box sides' term."""
    box_bottom: bool = False
    """Use a box's bottom side too. Off: a box's bottom is where the object meets the ground,
    below its lowest lidar return (ground removal takes those), so the silhouette's lowest edge
    lies above it."""


@dataclass(frozen=True)
class DefaultMethodConfig(Section):
    """The default method's stages: a coarse robust solve from every hypothesis, then a fine
    solve from the best few."""

    coarse_iterations: NonNegInt = 25
    """LM steps of the coarse stage run from every initial hypothesis."""
    refine_top_k: Count = 3
    """How many of the best coarse hypotheses are refined to convergence."""


@dataclass(frozen=True)
class ClosestConfig(Section):
    """The paper's Closest methods (``closest``, ``closest-affine``)."""

    pnp: PnPMethod = "iterative"
    """PnP solver of the paper's methods: iterative (LM seeded with the previous pose), sqpnp,
    or ransac (iterative inside RANSAC, for outliers)."""
    ransac_reprojection_px: PosFloat = 8.0
    """RANSAC inlier threshold, pixels (pnp = ransac, and the keypoint method's PnP)."""


@dataclass(frozen=True)
class KeypointConfig(Section):
    """The paper's keypoint method (Sec. 3.2)."""

    detector: Detector = "sift"
    """Keypoint method (Sec. 3.2): feature detector near the answer, sift, asift (SIFT on
    simulated affine tilts, ~10x slower) or orb. AKAZE is not in OpenCV 5's main modules."""
    coarse_detector: Literal["", "sift", "asift", "orb"] = "asift"
    """Detector until a step first moves the object's image by less than ``keypoint_pool_px``
    (asift finds the footprint rotated and foreshortened far from the answer); empty: always
    ``keypoint_detector``."""
    upright: bool = True
    """Describe keypoints at orientation 0 (no rotation invariance): the corners of a silhouette
    look alike up to their orientation, so rotation-invariant descriptors pair the wrong ones."""
    ratio: Annotated[float, Range(gt=0, le=1)] = 0.8
    """Lowe's ratio test: keep a match when its descriptor distance is below this fraction of
    the second best's."""
    cross_check: bool = True
    """Keep only mutual best matches (footprint -> mask and mask -> footprint)."""
    blur_px: NonNegFloat = 1.5
    """Gaussian blur (sigma, pixels) of the footprint and the mask before detection: binary
    images have staircase outlines that would otherwise be detected as corners."""
    shading: Literal["none", "depth"] = "none"
    """Footprint rendering: none (binary, like a mask) or depth (near cells bright)."""
    affine_premap: bool = True
    """Map the footprint onto the mask with the paper's eq. (5) before detecting keypoints."""
    lift: Literal["ray", "nearest"] = "ray"
    """3D point of a footprint keypoint: ray (its viewing ray at the depth of the nearest
    projected lidar point) or nearest (that lidar point, up to half a cell off)."""
    ransac_px: PosFloat = 4.0
    """Inlier threshold of the 2D affine RANSAC on each observation's matches, pixels."""
    min_inliers: Annotated[int, Range(ge=3)] = 4
    """An observation's matches are used when at least this many fit its affine map."""
    min_matches: Annotated[int, Range(ge=6)] = 8
    """Fewest pairs over all observations (and PnP inliers) for a PnP step."""
    pnp: PnPMethod = "iterative"
    """PnP solver of the keypoint method (see ``pnp``). ransac re-selects its inliers every
    iteration, which keeps the estimate jittering by a pixel or two."""
    max_iterations: Count = 30
    """Iteration limit of the keypoint method (each renders and matches every observation)."""
    pool_px: NonNegFloat = 5.0
    """Once a step moves the object's image by less than this (median over its points,
    pixels), the PnP steps pool the pairs of every iteration since (a larger step empties the
    pool): one iteration's keypoints alone jitter the estimate by a few pixels."""
    tol_px: PosFloat = 0.3
    """The keypoint method has converged when a step moves the object's image by less than
    this (median over its points), pixels."""
    pnp_ransac_px: PosFloat = 8.0
    """RANSAC inlier threshold of the keypoint PnP (``pnp = ransac``), pixels."""


@dataclass(frozen=True)
class QualityConfig(Section):
    """Thresholds of the result's own quality check (exit code 1 when it fails)."""

    min_iou: Annotated[float, FRACTION] = 0.6
    """Smallest acceptable mean footprint-vs-mask IoU."""
    max_edge_rms_ratio: PosFloat = 2.0
    """Largest acceptable RMS of the silhouette edge residuals, in units of their expected
    error (lidar sampling gap and mask noise)."""
    max_init_deviation_deg: Annotated[float, Range(gt=0, le=180)] = 100.0
    """The result may turn this far from the given initial guess or mounting; beyond, it is
    marked failed (a wrong mounting, or the object's points are not what the camera sees).
    Not checked with ``--mounting all``."""
    max_init_offset_m: PosFloat = 2.0
    """The camera may end this far (metres, its centre in the lidar frame) from where the initial
    guess or mounting puts it (the mountings: at the lidar); beyond, the result is marked failed
    (the object's points are not what the camera sees). Real rigs here: 0.2-0.9 m."""
    max_sigma_rotation_deg: PosFloat = 0.3
    """Geometry is 'weak' when a rotation axis's standard deviation exceeds this, degrees."""
    max_sigma_translation_m: PosFloat = 0.02
    """Geometry is 'weak' when a translation axis's standard deviation exceeds this, metres."""
    covariance_inflation: Annotated[float, Range(ge=1)] = 1.5
    """Standard deviations from the Jacobian are multiplied by this: edge errors correlate more
    than the noise model says (mask noise along the outline, pixel staircases), and over repeated
    simulated noise the errors came out 1.3-1.9x the model's sigmas (benchmarks/uncertainty.py)."""
    model_errors: bool = True
    """The sigmas allow for the model errors below (errors the solve does not estimate, which
    do not average out over frames); off: the noise part only."""
    model_mask_shift_px: NonNegFloat = 1.0
    """Model error the sigmas allow for: each observation's mask shifted by this much (one
    sigma, pixels; a segmenter's error, or lidar and camera out of sync while the object moves:
    10 ms at 1 m/s is 2 px at 3 m). 0 leaves it out."""
    model_mask_dilation_px: NonNegFloat = 0.5
    """Model error: each observation's outline drawn this much too far out or in (pixels)."""
    model_all_masks_shift_px: NonNegFloat = 0.3
    """Model error: every mask shifted alike (a pixel-centre convention), pixels."""
    model_range_bias_m: NonNegFloat = 0.01
    """Model error: every lidar range offset alike, metres."""
    model_error_warn_sigma: PosFloat = 3.0
    """A model error estimated at the result beyond this many of its sigmas, and beyond
    ``model_error_warn_px`` (``model_error_warn_m`` for the range), warns (it is in the data)."""
    model_error_warn_px: PosFloat = 1.0
    """Smallest mask shift or dilation worth a warning, pixels."""
    model_error_warn_m: PosFloat = 0.015
    """Smallest range offset worth a warning, metres."""
    min_points: Annotated[int, Range(ge=6)] = 6
    """Fewest object points an observation needs to be used."""
    min_box_sides: Annotated[int, Range(ge=6)] = 12
    """Fewest box sides a calibration from boxes only needs (FAIL below): each side is one
    number for 6 unknowns, and only a surplus lets the fit show the boxes' own errors."""
    fail_sigma_rotation_deg: PosFloat = 3.0
    """FAIL (not just warn) when a rotation axis's standard deviation exceeds this, degrees:
    the data do not determine the rotation well enough to use."""
    fail_sigma_translation_m: PosFloat = 0.25
    """FAIL when a translation axis's standard deviation exceeds this, metres."""
    min_mask_height_px: NonNegFloat = 24.0
    """Data check: a mask smaller than this (its bounding box's shorter side) is 'small in the
    image': one pixel of outline error then turns the estimate by a lot."""
    min_object_rings: NonNegInt = 4
    """Data check: an object crossed by fewer lidar rings is 'too far' for the lidar (its top
    and bottom outline are not sampled)."""
    min_depth_ratio: Annotated[float, Range(ge=1)] = 1.15
    """Data check: 'all at one depth' when the farthest observation is less than this many times
    as far as the nearest (depth and focal-length-like errors couple)."""
    min_image_spread: Annotated[float, FRACTION] = 0.15
    """Data check: 'all in one image region' when the mask centres span less than this fraction
    of the image diagonal."""
    min_motion_m: NonNegFloat = 0.20
    """Data check: an object that moved less than this (its lidar centroid) between two frames
    gives the second frame almost nothing new."""
    min_observation_iou: Annotated[float, FRACTION] = 0.45
    """Data check: a single observation whose footprint-vs-mask IoU is below this has a mask that
    disagrees with the lidar object's shape (named in the warning)."""
    outlier_residual_factor: Annotated[float, Range(gt=1)] = 2.5
    """Data check: an observation whose edge residual (in units of its expected error) exceeds
    this many times the median of all observations is an outlier (named in the warning)."""
    max_minimum_shift_sigma: PosFloat = 3.0
    """The paper's methods (closest, closest-affine, keypoints) WARN when refining their result
    with the default objective moves it by more than this many standard deviations on some
    axis (they stopped where their pairing is satisfied, not where the silhouettes fit), and
    FAIL when the move also exceeds ``max_sigma_rotation_deg`` / ``max_sigma_translation_m``."""
    bootstrap_samples: NonNegInt = 20
    """Bootstrap over observations (resampled with replacement, re-solved from the estimate) that
    checks the reported uncertainty; 0 disables. Needs at least ``bootstrap_min_observations``."""
    bootstrap_method: Literal["warm", "resolve"] = "warm"
    """How each bootstrap resample is solved: warm (the problem of all observations weighted
    by the resample's counts, from its one-step Gauss-Newton estimate, 3 LM steps: a quarter of
    the cost) or resolve (the problem rebuilt per resample, 8 LM steps from the estimate, as
    costly as the solve); they agree within 0.85-1.1 (benchmarks/uncertainty.py)."""
    bootstrap_min_observations: Annotated[int, Range(ge=2)] = 3
    """Fewest observations for the bootstrap (with two, resamples are single views)."""
    bootstrap_disagreement: Annotated[float, Range(gt=1)] = 3.0
    """Warn when the bootstrap spread exceeds the reported sigma by this factor on some axis
    (on good simulated data it reached 2.7x with 8 observations, 3.3x with 4)."""
    bootstrap_warn_min_observations: Annotated[int, Range(ge=2)] = 5
    """The disagreement warning needs this many observations (fewer: the bootstrap's own
    spread is too uncertain to judge the sigmas by)."""

    def problems(self) -> list[str]:
        out = []
        if self.fail_sigma_rotation_deg < self.max_sigma_rotation_deg:
            out.append("fail_sigma_rotation_deg: must be >= max_sigma_rotation_deg")
        if self.fail_sigma_translation_m < self.max_sigma_translation_m:
            out.append("fail_sigma_translation_m: must be >= max_sigma_translation_m")
        return out


@dataclass(frozen=True)
class ExtractionConfig(Section):
    """Finding each masked object's points in whole lidar scans (Sec. 3.4 of the paper)."""

    view_margin_deg: Annotated[float, Range(ge=0, le=180)] = 80.0
    """In-view cut: keep points within the camera's half field of view plus this margin around
    the guessed optical axis (45 deg on each of roll, pitch and yaw, the paper's initial error,
    tilts the optical axis by up to 65 deg)."""
    min_range_m: NonNegFloat = 0.5
    """Points closer than this to the lidar are dropped (the robot itself)."""
    max_range_m: PosFloat = 80.0
    """Points farther than this are dropped."""
    ground_threshold_m: PosFloat = 0.10
    """Points closer than this to the local ground plane are ground."""
    ground_cell_m: PosFloat = 4.0
    """Size of the cells in which the ground height is re-estimated (slopes, bumps)."""
    ground_max_tilt_deg: Annotated[float, Range(ge=0, le=90)] = 25.0
    """Largest angle between the ground normal and the lidar z axis."""
    regrow_height_m: NonNegFloat = 0.04
    """Near-ground points this high above the ground that touch an object are given back to it
    (wheels, feet)."""
    cluster_gap_m: PosFloat = 0.25
    """Neighbouring returns belong to one cluster when their ranges differ by less than this..."""
    cluster_gap_per_m: NonNegFloat = 0.04
    """...plus this fraction of their range."""
    fragment_gap_m: NonNegFloat = 0.4
    """A cluster at most a quarter the size of a bigger one within this distance joins it."""
    min_cluster_points: Count = 12
    """Smallest cluster considered as an object."""
    max_cluster_size_m: PosFloat = 15.0
    """Largest object extent considered."""
    change_distance_m: PosFloat = 0.2
    """A point counts as moved when no point of another scan lies within this distance."""
    max_solid_angle_ratio: Annotated[float, Range(ge=1)] = 3.0
    """A cluster can be a mask's object when their solid angles differ by at most this factor."""
    refine: bool = True
    """After a calibration that passes its quality check, re-select each object's points as those
    projecting into its mask (at the object's depth), and solve again from there."""
    refine_margin_px: NonNegFloat = 2.0
    """Mask dilation (for the object's own cluster) and erosion (for other points) when refining."""
    max_bearing_misfit_deg: PosFloat = 6.0
    """An association is accepted when every object's bearing fits the common rotation this well."""
    min_overlap: Annotated[float, Range(gt=0, le=1)] = 0.1
    """Association by projection (:mod:`icpnp.objects.choose`): a cluster is a mask's object
    when, projected under an extrinsic hypothesis, the share of its points inside the mask
    times the share of the mask its points cover is at least this; a hypothesis is used when
    the median mask's best cluster reaches it (else the bearings alone decide)."""
    ambiguity_ratio: Annotated[float, Range(gt=0, le=1)] = 0.7
    """A second cluster at another depth whose overlap is at least this fraction of the best's
    makes the match ambiguous: the object's track decides, else the observation is dropped."""
    segments: Literal["auto", "on", "off"] = "auto"
    """The masks are a full-image segmentation (SAM's automatic masks): leave out those that
    cannot be one object's silhouette before the association (:mod:`icpnp.objects.segments`).
    ``auto``: when a frame has 16 masks or more."""
    segment_max_share: Annotated[float, FRACTION] = 0.1
    """A segment larger than this share of the image is road, sky or a wall."""
    segment_min_px: Count = 400
    """A segment under this many pixels is too small to draw an outline."""
    segment_min_solid: Annotated[float, FRACTION] = 0.8
    """A segment whose largest connected part holds less than this share of it is in pieces."""
    segment_min_fill: Annotated[float, FRACTION] = 0.3
    """A segment that fills less than this share of its bounding box is sparse."""
    segment_part_of: Annotated[float, FRACTION] = 0.8
    """A segment with this share inside a larger kept segment is part of it."""
    close_guess: bool = False
    """The initial guess is within a degree or two of the answer (a warm start: each window of
    ``icpnp monitor`` after the first): association scores only that guess, not the
    far-start hypotheses, and polishes it with the fine steps alone (1 and 0.5 degrees)."""
    max_observations: NonNegInt = 0
    """Choose at most this many useful observations before extracting (0: use all):
    :func:`icpnp.selection.choose_observations` leaves out masks cut by the image border or
    under 24 px, then keeps the most varied in apparent size and image position; each
    choice is reported (an info check)."""
    deskew: bool = False
    """Deskew every scan to the camera's instant before extraction (:mod:`icpnp.objects.ego`):
    ego motion from registering consecutive scans, per-point time from the ``timestamp`` field
    or the azimuth. For driving recordings whose scans are not motion compensated (KITTI raw);
    KITTI odometry's scans already are."""
    deskew_sweep_s: PosFloat = 0.1034
    """Duration of one lidar turn, seconds (KITTI's HDL-64E: 103.4 ms)."""
    deskew_seam_deg: Annotated[float, Range(ge=-180, le=180)] = 180.0
    """Azimuth (atan2(y, x), degrees) where a sweep starts (KITTI: 180, the rear)."""
    deskew_camera_offset_s: float = 0.0
    """The camera's instant minus the middle of the sweep, seconds (KITTI raw triggers its
    cameras at mid-sweep; image_02 is stamped 10.5 ms later)."""
    min_return_ratio: Annotated[float, Range(ge=0, le=1)] = 0.45
    """An object whose returns (their scan-grid cells) cover less than this share of its mask's
    solid angle is dropped: dark paint or glass left its outline unsampled (measured on KITTI
    raw: a black car 0.28-0.39, other cars 0.6-1.25). 0 keeps every one."""
    track_tolerance_m: PosFloat = 1.5
    """Consecutive frames (scans aligned on the static scene): an object's chosen clusters may
    leave its track (parked: one place; moving: constant velocity) by this much, metres (what
    the lidar sees of a car shifts over its body as the viewpoint changes)."""

    def problems(self) -> list[str]:
        if self.max_range_m <= self.min_range_m:
            return [f"max_range_m: must be > min_range_m ({self.min_range_m:g})"]
        return []


@dataclass(frozen=True)
class RigConfig(Section):
    """Several cameras on one lidar (:mod:`icpnp.rig`): the known camera-to-camera links."""

    link_sigma_rotation_deg: PosFloat = 0.05
    """Uncertainty of a known camera-to-camera rotation that states none (a stereo pair's
    factory calibration: a few hundredths of a degree), degrees."""
    link_sigma_translation_m: PosFloat = 0.002
    """Uncertainty of a known camera-to-camera translation that states none, metres."""
    max_link_strain: PosFloat = 3.0
    """A joint result may depart from a link by this many of the link's sigmas; beyond, the
    cameras' own observations contradict the link (a wrong link, or a camera that moved): WARN."""
    fail_link_strain: PosFloat = 10.0
    """Beyond this many of a link's sigmas, the cameras' observations contradict the link so
    much that neither camera's result can be trusted: FAIL (both cameras of the link)."""
    restart_rotation_deg: PosFloat = 1.0
    """A linked camera whose own result is this far (or ``restart_translation_m``) from the best
    linked camera's carried through the link, or fails, is calibrated again from that carried
    extrinsic (its objects found again with it) before the joint solve."""
    restart_translation_m: PosFloat = 0.1
    """See ``restart_rotation_deg``, metres."""
    max_own_disagreement: PosFloat = 4.0
    """A camera's own result may differ from the joint one by this many sigmas (both
    uncertainties combined), or by less than 3 of the rig's sigmas, before the rig says so
    (WARN: the camera's own observations and the rig disagree)."""

    def problems(self) -> list[str]:
        if self.fail_link_strain <= self.max_link_strain:
            return [f"fail_link_strain: must be > max_link_strain ({self.max_link_strain:g})"]
        return []


@dataclass(frozen=True)
class MonitorConfig(Section):
    """Drift monitoring over a long recording (``icpnp monitor``, :mod:`icpnp.fleet.monitor`):
    sliding windows of frames, each calibrated, and a change detector on the results."""

    window_frames: Annotated[int, Range(ge=2)] = 10
    """Frames per window (each window is one calibration)."""
    every_frames: Annotated[int, Range(ge=1)] = 5
    """A window ends every this many frames (windows overlap when it is below
    ``window_frames``)."""
    stride: Annotated[int, Range(ge=1)] = 1
    """Use every this-many-th frame of the recording (a 10 Hz drive at 2 Hz: 5)."""
    baseline_windows: Annotated[int, Range(ge=1)] = 4
    """Windows whose median is the reference the changes are measured from (without
    ``--reference``), and again after each detected change."""
    sigma_floor_deg: NonNegFloat = 0.03
    """Added (in quadrature) to every window's rotation sigmas: the spread a window's estimate
    has beyond its own sigma (other objects in every window), degrees."""
    sigma_floor_m: NonNegFloat = 0.005
    """The same for the translation sigmas, metres."""
    cusum_drift_sigma: PosFloat = 1.0
    """CUSUM allowance k: standardised departures below this do not accumulate (sigmas); the
    detector is tuned to changes of 2k sigmas and more."""
    cusum_threshold_sigma: PosFloat = 7.0
    """CUSUM decision threshold h: a change is flagged when a departure's sum exceeds it. The
    departures are counted at the weight of independent windows (overlapping windows share
    frames: ``z * sqrt(every_frames / window_frames)``), so the false alarm rate does not depend
    on the overlap. With k = 1 and h = 7, a sum of independent standard normal departures runs
    about 6e6 windows between false alarms (Siegmund's approximation), six axes and two sides
    about 5e5 (700 hours of windows every 5 s); h = 6 would give ~7e4, h = 8 ~4e6 (each step of
    h costs a 0.3 degree knock about one window of delay)."""
    cusum_clip_sigma: PosFloat = 6.0
    """A window's standardised departure counts at most this much: one wild window, or the
    two that share a stretch of bad frames, never raise a change alone (with the defaults,
    three windows at least)."""
    min_window_observations: Annotated[int, Range(ge=1)] = 4
    """A window with fewer observations is not calibrated (too little to judge a change)."""
    frame_observations: Annotated[int, Range(ge=1)] = 3
    """Objects used per frame at most, chosen before their points are looked for (whole in
    view, big enough, then the most varied: :func:`icpnp.selection.choose_observations`): a
    street frame has a dozen masked cars, and a window of them is plenty."""
    reacquire_after_windows: Annotated[int, Range(ge=1)] = 2
    """After this many warm windows in a row that FAIL (or whose solve fails), the next
    window is calibrated from the start again (far starts from the last good result): a knock
    too big for the warm solve to follow is found, not lost."""
    baseline_pool_windows: Annotated[int, Range(ge=1)] = 200
    """The baseline (without ``--reference``) is the median of at most this many windows: each
    window joins it ``2 * baseline_windows`` windows after it was compared with it (not while a
    sum stands above h / 2), until the pool is full; then it stays (a slow creep is then found
    too)."""

    def problems(self) -> list[str]:
        if self.every_frames > self.window_frames:
            return [
                f"every_frames: {self.every_frames} is more than window_frames "
                f"({self.window_frames}): frames between the windows would be read for nothing"
            ]
        if self.baseline_pool_windows < self.baseline_windows:
            return [
                f"baseline_pool_windows: {self.baseline_pool_windows} is below "
                f"baseline_windows ({self.baseline_windows})"
            ]
        return []


@dataclass(frozen=True)
class SceneConfig(Section):
    """The scene stage (:mod:`icpnp.scene`): after the objects, every scan's depth edges matched
    to its image's edges, solved jointly with the object terms."""

    mode: Literal["auto", "on", "off"] = "auto"
    """``auto``: run where frames have images (and say so when they do not); ``on``: the same,
    and an error when no frame has an image; ``off``: objects only."""
    blur_px: Annotated[tuple[float, ...], POSITIVE] = (8.0, 4.0, 2.0, 1.0)
    """Coarse to fine: the image is blurred by each of these (Gaussian sigma, pixels) before its
    edges are found, and each level is solved from the last one's answer."""
    iterations: Count = 12
    """LM iterations per level (twice as many at the finest, whose convergence the verdict
    judges)."""
    sigma_px: PosFloat = 1.0
    """An image edge's location error, pixels (the lidar's own sampling error, a third of a
    column's width, is added to it)."""
    correlation_px: PosFloat = 48.0
    """Length along an outline over which edge errors are taken as shared: each depth-edge
    point counts as spacing / this many independent measurements (a whole pole or roof line
    errs together: the image edge's place, the outline the camera sees from its own place)."""
    max_gap_px: PosFloat = 4.0
    """Depth edges whose sampling gap (the angle between the near ray and the far one, in image
    pixels) is wider than this are not used: the outline could be anywhere in the gap, and seen
    from the camera's place a rounded or boxy top lies lower still (parallax). A 32-beam
    lidar's top and bottom edges (1.5 deg: 16 px) are left out, its left and right ones (0.35
    deg: 4 px) kept."""
    wide_gap_min_range_m: PosFloat = 1e9
    """... except from this range on (default: never), where the camera's view of an outline
    differs less from the lidar's (README, "Scene refinement": no gain measured at 10 m)."""
    max_edges_per_frame: Count = 1500
    """Depth-edge points used per frame at most (a random, seeded subsample)."""
    min_jump_m: PosFloat = 0.5
    """A depth edge: the far side at least this much farther than the near side, metres."""
    min_jump_ratio: NonNegFloat = 0.1
    """... and at least this share of the near side's range farther."""
    max_range_m: PosFloat = 60.0
    """Depth edges farther than this are not used (their lidar points are sparse)."""
    object_margin_m: NonNegFloat = 0.3
    """Scan points within this of an object's points are the object terms' own, not the
    scene's."""
    match_px: PosFloat = 2.0
    """A depth edge within this of an image edge of its orientation counts as matched."""
    chance_shift_px: PosFloat = 8.0
    """The chance level of matching: the share matched with every projection shifted this much
    (eight directions), which is what edges that are not the depth edges give."""
    min_support: Annotated[float, FRACTION] = 0.12
    """The stage's result is used only when at least this share of its sharp depth edges (own
    error within ``match_px``) more than chance is matched ..."""
    min_matched: Count = 40
    """... and at least this many depth edges more than chance are matched; otherwise the
    image's edges do not show the scan's depth edges, and the result is the objects' alone."""
    agreement_sigma: PosFloat = 3.0
    """The scene and object-only results disagree (WARN) when they differ by more than this
    many of their combined sigmas on some axis."""
    threads: NonNegInt = 0
    """Threads for the per-frame work (depth edges, image edges and their tables), which runs
    beside the solve; 0: ``OMP_NUM_THREADS`` when it is set (a batch worker's 1), else as many
    as the CPUs this process may use, at most 4. The result does not depend on it (but for
    rounding: BLAS calls made beside other threads' may round differently, 1e-13 m)."""


@dataclass(frozen=True)
class CalibrationConfig(Section):
    """Every section of a calibration (the YAML of ``--config`` and of a run's config.yaml)."""

    solver: SolverConfig = field(default_factory=SolverConfig)
    start: StartConfig = field(default_factory=StartConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    default: DefaultMethodConfig = field(default_factory=DefaultMethodConfig)
    closest: ClosestConfig = field(default_factory=ClosestConfig)
    keypoints: KeypointConfig = field(default_factory=KeypointConfig)
    quality: QualityConfig = field(default_factory=QualityConfig)
    extraction: ExtractionConfig = field(default_factory=ExtractionConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)

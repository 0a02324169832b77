"""Camera model: pinhole intrinsics with the distortion models ROS camera_info uses.

Supported ``distortion_model`` values (as in ROS ``sensor_msgs/CameraInfo``):

- ``"none"``: ideal pinhole (also used for rectified images).
- ``"plumb_bob"``: OpenCV's radial-tangential model, D = (k1, k2, p1, p2[, k3]).
- ``"rational_polynomial"``: OpenCV's rational model, D = (k1, k2, p1, p2, k3, k4, k5, k6).
- ``"equidistant"``: OpenCV's fisheye (Kannala-Brandt) model, D = (k1, k2, k3, k4).

Pixel coordinates follow OpenCV and ROS: (u, v) = (column, row), integers at pixel centres, so the
image spans u in [-0.5, width - 0.5). Points are in the camera optical frame: x right, y down,
z forward. Projection agrees with ``cv2.projectPoints`` / ``cv2.fisheye.projectPoints``.

Distortion polynomials fold back at large field angles and would map far-off points into the
image; :class:`Camera` computes the radius up to which the model is monotonic and marks points
beyond it (and points behind the camera) as not valid instead of returning a wrong pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpnp.errors import ConfigError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

DISTORTION_MODELS = ("none", "plumb_bob", "rational_polynomial", "equidistant")
_N_COEFFS = {"none": 0, "plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
_ALIASES = {"": "none", "pinhole": "none", "radtan": "plumb_bob", "fisheye": "equidistant"}

MIN_DEPTH_M = 1e-3
"""Points closer than this along the optical axis (or behind it) do not project."""


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated camera: image size, intrinsic matrix K and lens distortion.

    Args:
        width: image width in pixels.
        height: image height in pixels.
        K: (3, 3) intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]].
        distortion_model: one of :data:`DISTORTION_MODELS` (ROS names; aliases radtan, fisheye).
        D: distortion coefficients in the order of the model; shorter lists are zero-padded
            (plumb_bob with 4 coefficients is common).
        name: free text, e.g. the ROS camera_name.
    """

    width: int
    height: int
    K: FloatArray
    distortion_model: str = "none"
    D: tuple[float, ...] = ()
    name: str = field(default="camera", compare=False)

    def __post_init__(self) -> None:
        model = _ALIASES.get(self.distortion_model, self.distortion_model)
        if model not in DISTORTION_MODELS:
            raise ConfigError(
                f"unknown distortion_model {self.distortion_model!r}; "
                f"expected one of {', '.join(DISTORTION_MODELS)}"
            )
        K = np.array(self.K, dtype=float).reshape(3, 3)
        if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1.0:
            raise ConfigError(f"camera matrix K is not a valid intrinsic matrix: {K.tolist()}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ConfigError(f"image size {self.width}x{self.height} is not positive")
        n = _N_COEFFS[model]
        d = [float(x) for x in self.D]
        if len(d) > n and any(abs(x) > 0 for x in d[n:]):
            raise ConfigError(f"{model} takes {n} distortion coefficients, got {len(d)}: {d}")
        d = (d + [0.0] * n)[:n]
        if not all(np.isfinite(d)):
            raise ConfigError(f"distortion coefficients are not finite: {d}")
        K.setflags(write=False)
        object.__setattr__(self, "distortion_model", model)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", tuple(d))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # ------------------------------------------------------------------ basic properties
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    def D_opencv(self) -> FloatArray:
        """Distortion coefficients as OpenCV expects them for this model."""
        return np.array(self.D, dtype=float)

    def with_size(self, width: int, height: int) -> Camera:
        """The same camera with intrinsics scaled to another image size (e.g. a downscaled mask)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        # pixel centres: u' + 0.5 = (u + 0.5) * s
        K[0, 2] = (self.cx + 0.5) * sx - 0.5
        K[1, 2] = (self.cy + 0.5) * sy - 0.5
        return Camera(width, height, K, self.distortion_model, self.D, self.name)

    # ------------------------------------------------------------------ distortion in normalised coords
    def distort_normalized(self, xy: ArrayLike) -> FloatArray:
        """Apply lens distortion to undistorted normalised coordinates (N, 2) -> (N, 2)."""
        return self._distort(np.asarray(xy, dtype=float).reshape(-1, 2), jacobian=False)[0]

    def _distort(self, xy: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        """Distorted normalised coords and, optionally, their Jacobian (N, 2, 2) wrt (x, y)."""
        x, y = xy[:, 0], xy[:, 1]
        m = self.distortion_model
        if m == "none":
            J = np.broadcast_to(np.eye(2), (len(xy), 2, 2)).copy() if jacobian else None
            return xy.copy(), J
        if m == "equidistant":
            return self._distort_fisheye(x, y, jacobian)
        return self._distort_radtan(x, y, jacobian)

    def _distort_radtan(
        self, x: FloatArray, y: FloatArray, jacobian: bool
    ) -> tuple[FloatArray, FloatArray | None]:
        d = self.D
        k1, k2, p1, p2, k3 = d[0], d[1], d[2], d[3], d[4]
        k4, k5, k6 = (d[5], d[6], d[7]) if len(d) == 8 else (0.0, 0.0, 0.0)
        r2 = x * x + y * y
        num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        radial = num / den
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        out = np.stack([xd, yd], axis=1)
        if not jacobian:
            return out, None
        dnum = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        dden = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
        dradial_dr2 = (dnum * den - num * dden) / (den * den)
        drad_dx, drad_dy = dradial_dr2 * 2.0 * x, dradial_dr2 * 2.0 * y
        J = np.empty((len(x), 2, 2))
        J[:, 0, 0] = radial + x * drad_dx + 2.0 * p1 * y + 6.0 * p2 * x
        J[:, 0, 1] = x * drad_dy + 2.0 * p1 * x + 2.0 * p2 * y
        J[:, 1, 0] = y * drad_dx + 2.0 * p1 * x + 2.0 * p2 * y
        J[:, 1, 1] = radial + y * drad_dy + 6.0 * p1 * y + 2.0 * p2 * x
        return out, J

    def _distort_fisheye(
        self, x: FloatArray, y: FloatArray, jacobian: bool
    ) -> tuple[FloatArray, FloatArray | None]:
        k1, k2, k3, k4 = self.D
        r = np.sqrt(x * x + y * y)
        th = np.arctan(r)
        th2 = th * th
        thd = th * (1.0 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
        small = r < 1e-9
        safe_r = np.where(small, 1.0, r)
        scale = np.where(small, 1.0, thd / safe_r)
        out = np.stack([x * scale, y * scale], axis=1)
        if not jacobian:
            return out, None
        dthd_dth = 1.0 + th2 * (3.0 * k1 + th2 * (5.0 * k2 + th2 * (7.0 * k3 + th2 * 9.0 * k4)))
        dth_dr = 1.0 / (1.0 + r * r)
        # d(scale)/dr = (thd' * r - thd) / r^2 ; scale -> 1 and its derivative -> 0 as r -> 0
        dscale_dr = np.where(small, 0.0, (dthd_dth * dth_dr * safe_r - thd) / (safe_r * safe_r))
        ux, uy = np.where(small, 0.0, x / safe_r), np.where(small, 0.0, y / safe_r)
        J = np.empty((len(x), 2, 2))
        J[:, 0, 0] = scale + x * dscale_dr * ux
        J[:, 0, 1] = x * dscale_dr * uy
        J[:, 1, 0] = y * dscale_dr * ux
        J[:, 1, 1] = scale + y * dscale_dr * uy
        return out, J

    @cached_property
    def max_valid_radius(self) -> float:
        """Largest undistorted normalised radius tan(theta) up to which distortion is monotonic.

        Beyond it the polynomial folds back; such points are reported as not valid.
        """
        if self.distortion_model == "none":
            return float("inf")
        if self.distortion_model == "equidistant":
            th = np.linspace(0.0, np.pi / 2 - 1e-6, 20001)
            k1, k2, k3, k4 = self.D
            th2 = th * th
            dthd = 1.0 + th2 * (3 * k1 + th2 * (5 * k2 + th2 * (7 * k3 + th2 * 9 * k4)))
            bad = np.nonzero(dthd <= 0.0)[0]
            th_max = th[bad[0] - 1] if len(bad) else th[-1]
            return float(np.tan(th_max)) if th_max < np.pi / 2 - 1e-3 else float("inf")
        d = self.D
        k4, k5, k6 = (d[5], d[6], d[7]) if len(d) == 8 else (0.0, 0.0, 0.0)
        r = np.linspace(0.0, 20.0, 200001)[1:]
        r2 = r * r
        num = 1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]))
        den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        rd = r * num / den
        bad = np.nonzero((np.diff(rd) <= 0.0) | (den[1:] <= 0.0))[0]
        return float(r[bad[0]]) if len(bad) else float("inf")

    # ------------------------------------------------------------------ projection
    def project(self, points_cam: ArrayLike) -> tuple[FloatArray, BoolArray]:
        """Project points (N, 3) in the camera optical frame to pixels.

        Returns:
            uv_px: (N, 2) float64 pixel coordinates; NaN where the point does not project.
            valid: (N,) bool, True where the point is in front of the camera and inside the range
                where the distortion model is valid. Use :meth:`in_image` for the image bounds.
        """
        uv, valid, _ = self._project(np.asarray(points_cam, dtype=float).reshape(-1, 3), False)
        return uv, valid

    def project_with_jacobian(
        self, points_cam: ArrayLike
    ) -> tuple[FloatArray, BoolArray, FloatArray]:
        """Like :meth:`project`, plus the Jacobian d(uv)/d(point) (N, 2, 3) in pixels per metre."""
        uv, valid, J = self._project(np.asarray(points_cam, dtype=float).reshape(-1, 3), True)
        assert J is not None
        return uv, valid, J

    def _project(
        self, p: FloatArray, jacobian: bool
    ) -> tuple[FloatArray, BoolArray, FloatArray | None]:
        z = p[:, 2]
        valid = np.isfinite(p).all(axis=1) & (z > MIN_DEPTH_M)
        zs = np.where(valid, z, 1.0)
        xy = p[:, :2] / zs[:, None]
        r = np.hypot(xy[:, 0], xy[:, 1])
        valid &= r <= self.max_valid_radius
        xy[~valid] = 0.0
        xyd, Jd = self._distort(xy, jacobian)
        K = self.K
        u = K[0, 0] * xyd[:, 0] + K[0, 1] * xyd[:, 1] + K[0, 2]
        v = K[1, 1] * xyd[:, 1] + K[1, 2]
        uv = np.stack([u, v], axis=1)
        uv[~valid] = np.nan
        if not jacobian:
            return uv, valid, None
        assert Jd is not None
        Kd = np.array([[K[0, 0], K[0, 1]], [0.0, K[1, 1]]])
        Jxy = np.zeros((len(p), 2, 3))  # d(x, y)/d(X, Y, Z)
        Jxy[:, 0, 0] = 1.0 / zs
        Jxy[:, 1, 1] = 1.0 / zs
        Jxy[:, 0, 2] = -xy[:, 0] / zs
        Jxy[:, 1, 2] = -xy[:, 1] / zs
        J = np.einsum("ij,njk,nkl->nil", Kd, Jd, Jxy)
        J[~valid] = 0.0
        return uv, valid, J

    def in_image(self, uv_px: ArrayLike, margin_px: float = 0.0) -> BoolArray:
        """True where pixels (N, 2) fall inside the image, shrunk by ``margin_px`` on every side."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            return (
                (uv[:, 0] >= -0.5 + margin_px)
                & (uv[:, 0] < self.width - 0.5 - margin_px)
                & (uv[:, 1] >= -0.5 + margin_px)
                & (uv[:, 1] < self.height - 0.5 - margin_px)
            )

    # ------------------------------------------------------------------ back-projection
    def undistort(self, uv_px: ArrayLike, iterations: int = 20) -> FloatArray:
        """Undistorted normalised coordinates (N, 2) of pixels (N, 2): the inverse of projection.

        Uses Newton steps on the distortion model (converges where OpenCV's fixed-point iteration
        can stall on strong distortion). Returns NaN rows where it does not converge.
        """
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        K = self.K
        yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
        xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        target = np.stack([xd, yd], axis=1)
        if self.distortion_model == "none":
            return target
        xy = self._initial_undistort(target)
        for _ in range(iterations):
            f, J = self._distort(xy, jacobian=True)
            assert J is not None
            err = f - target
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            dx = (J[:, 1, 1] * err[:, 0] - J[:, 0, 1] * err[:, 1]) / det
            dy = (-J[:, 1, 0] * err[:, 0] + J[:, 0, 0] * err[:, 1]) / det
            xy = xy - np.stack([dx, dy], axis=1)
            if np.nanmax(np.abs(err), initial=0.0) < 1e-12:
                break
        residual = np.abs(self._distort(xy, jacobian=False)[0] - target).max(axis=1)
        bad = ~(residual < 1e-8) | (np.hypot(xy[:, 0], xy[:, 1]) > self.max_valid_radius)
        xy[bad] = np.nan
        return xy

    def _initial_undistort(self, target: FloatArray) -> FloatArray:
        if self.distortion_model == "equidistant":
            # invert theta_d ~ theta, r = tan(theta): a good start for Newton
            rd = np.hypot(target[:, 0], target[:, 1])
            th = np.clip(rd, 0.0, np.pi / 2 - 1e-3)
            scale = np.where(rd > 1e-12, np.tan(th) / np.maximum(rd, 1e-12), 1.0)
            return target * scale[:, None]
        return target.copy()

    def unproject(self, uv_px: ArrayLike) -> FloatArray:
        """Unit viewing rays (N, 3) in the camera optical frame through pixels (N, 2)."""
        xy = self.undistort(uv_px)
        rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    @cached_property
    def max_view_angle_rad(self) -> float:
        """Largest angle between the optical axis and the ray through any image border pixel."""
        w, h = self.width, self.height
        n = 64
        u = np.concatenate(
            [np.linspace(-0.5, w - 0.5, n)] * 2 + [np.full(n, -0.5), np.full(n, w - 0.5)]
        )
        v = np.concatenate(
            [np.full(n, -0.5), np.full(n, h - 0.5)] + [np.linspace(-0.5, h - 0.5, n)] * 2
        )
        rays = self.unproject(np.stack([u, v], axis=1))
        rays = rays[np.isfinite(rays).all(axis=1)]
        if len(rays) == 0:
            return float(np.pi / 2)
        return float(np.arccos(np.clip(rays[:, 2].min(), -1.0, 1.0)))

    def is_close(self, other: Camera, tol: float = 1e-9) -> bool:
        """True when both cameras have the same size, model and (to ``tol``) K and D."""
        return (
            self.size == other.size
            and self.distortion_model == other.distortion_model
            and np.allclose(self.K, other.K, atol=tol)
            and np.allclose(self.D, other.D, atol=tol)
        )

    def pixel_grid(self) -> FloatArray:
        """(height * width, 2) pixel centres (u, v), row-major."""
        v, u = np.mgrid[0 : self.height, 0 : self.width]
        return np.stack([u.ravel(), v.ravel()], axis=1).astype(float)

    def __repr__(self) -> str:
        return (
            f"Camera({self.width}x{self.height}, fx={self.fx:.1f}, fy={self.fy:.1f}, "
            f"cx={self.cx:.1f}, cy={self.cy:.1f}, {self.distortion_model}, D={list(self.D)})"
        )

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
from numpy.polynomial import Polynomial
from numpy.typing import ArrayLike, NDArray

from icpnp.errors import ConfigError
from icpnp.geometry import finite_rows

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

DISTORTION_MODELS = ("none", "plumb_bob", "rational_polynomial", "equidistant")
_N_COEFFS = {"none": 0, "plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
_ALIASES = {"": "none", "pinhole": "none", "radtan": "plumb_bob", "fisheye": "equidistant"}

MIN_DEPTH_M = 1e-3
"""Points closer than this along the optical axis (or behind it) do not project."""


def _first_positive_root(polys: list[Polynomial]) -> float:
    """Smallest real root > 0 of any of the polynomials (inf when there is none)."""
    best = float("inf")
    for poly in polys:
        roots = poly.roots()
        real = roots.real[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots))]
        real = real[real > 0.0]
        if len(real):
            best = min(best, float(real.min()))
    return best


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
        try:
            K = np.array(self.K, dtype=float).reshape(3, 3)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"camera matrix K must be 3x3 numbers, got {self.K!r}") from err
        # project() reads only fx, s, cx, fy, cy: any other entry must have its fixed value
        if (
            not np.all(np.isfinite(K))
            or K[0, 0] <= 0
            or K[1, 1] <= 0
            or K[2, 2] != 1.0
            or np.any(K[[1, 2, 2], [0, 0, 1]] != 0.0)
        ):
            raise ConfigError(f"camera matrix K is not a valid intrinsic matrix: {K.tolist()}")
        try:
            width, height = int(self.width), int(self.height)
            d = [float(x) for x in self.D]
        except (TypeError, ValueError) as err:
            raise ConfigError(f"invalid image size or distortion coefficients: {err}") from err
        if width <= 0 or height <= 0:
            raise ConfigError(f"image size {self.width}x{self.height} is not positive")
        n = _N_COEFFS[model]
        if not all(np.isfinite(d)):
            raise ConfigError(f"distortion coefficients are not finite: {d}")
        if len(d) > n and any(abs(x) > 0 for x in d[n:]):
            raise ConfigError(f"{model} takes {n} distortion coefficients, got {len(d)}: {d}")
        d = (d + [0.0] * n)[:n]
        K.setflags(write=False)
        object.__setattr__(self, "distortion_model", model)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", tuple(d))
        object.__setattr__(self, "width", width)
        object.__setattr__(self, "height", height)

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

    # ------------------------------------------------------------ distortion in normalised coords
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
    def is_pinhole(self) -> bool:
        """No distortion: the ``none`` model, or a plumb_bob / rational_polynomial model whose
        coefficients are all zero (what ROS writes for rectified images). Projection then takes
        the pinhole path (the same pixels, without the distortion's bookkeeping)."""
        if self.distortion_model == "none":
            return True
        return self.distortion_model != "equidistant" and not any(float(d) != 0.0 for d in self.D)

    @cached_property
    def max_valid_radius(self) -> float:
        """Largest undistorted normalised radius tan(theta) up to which projection is one-to-one.

        Distortion polynomials fold back at large field angles and would map far off-axis points
        onto pixels that belong to other rays; points beyond this radius are reported as not
        valid. Over the whole half-space z > 0 (a lens that folds only at 87 degrees still
        folds), it is the first positive root of the radial map's derivative (or of the rational
        model's denominator) and, with tangential terms, the radius inside which they cannot
        make two rays meet (see :meth:`_injective_radius`).
        """
        if self.is_pinhole:
            return float("inf")
        s = Polynomial([0.0, 1.0])  # s = r^2 (radtan) or theta^2 (equidistant)
        if self.distortion_model == "equidistant":
            k1, k2, k3, k4 = self.D
            # d theta_d / d theta = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3 + 9 k4 s^4
            s_max = _first_positive_root([Polynomial([1.0, 3 * k1, 5 * k2, 7 * k3, 9 * k4])])
            th_max = np.sqrt(s_max)
            return float(np.tan(th_max)) if th_max < np.pi / 2 - 1e-3 else float("inf")
        num, den = self._radial_polynomials()
        # r_d = r num(s) / den(s);  d r_d / d r = [num den + 2 s (num' den - num den')] / den^2
        slope = num * den + 2.0 * s * (num.deriv() * den - num * den.deriv())
        # stop just short of a pole of the rational model, where r_d is infinite
        pole = float(np.sqrt(_first_positive_root([den]))) * (1.0 - 1e-9)
        fold = min(float(np.sqrt(_first_positive_root([slope]))), pole)
        return self._injective_radius(fold, num, den, slope)

    def _radial_polynomials(self) -> tuple[Polynomial, Polynomial]:
        """Numerator and denominator of the radial factor of plumb_bob / rational, in s = r^2."""
        d = self.D
        k4, k5, k6 = (d[5], d[6], d[7]) if len(d) == 8 else (0.0, 0.0, 0.0)
        return Polynomial([1.0, d[0], d[1], d[4]]), Polynomial([1.0, k4, k5, k6])

    def _injective_radius(
        self, fold: float, num: Polynomial, den: Polynomial, slope: Polynomial
    ) -> float:
        """Radius r_m <= fold of a disk on which radial + tangential distortion is one-to-one.

        The radial map R has singular values r_d / r and d r_d / d r; with m their minimum over
        the disk, |R(a) - R(b)| >= m |a - b|. The tangential map T is quadratic, so its Jacobian
        norm is at most c r_m on the disk and |T(a) - T(b)| <= c r_m |a - b|. Two points of the
        disk with the same image need m <= c r_m, so the disk is safe while m > c r_m.
        """
        p1, p2 = self.D[2], self.D[3]
        if (p1 == 0.0 and p2 == 0.0) or fold <= 1e-4:
            return fold
        phi = np.linspace(0.0, 2.0 * np.pi, 721)
        x, y = np.cos(phi), np.sin(phi)
        a, b, e = 2 * p1 * y + 6 * p2 * x, 2 * p1 * x + 2 * p2 * y, 6 * p1 * y + 2 * p2 * x
        # largest |eigenvalue| of the symmetric tangential Jacobian [[a, b], [b, e]] at r = 1
        c = 1.01 * float(np.max(np.abs((a + e) / 2) + np.hypot((a - e) / 2, b)))
        r = np.geomspace(1e-4, min(fold, 1e6), 20001)
        s = r * r
        sigma = np.minimum(num(s) / den(s), slope(s) / den(s) ** 2)
        bad = np.nonzero(np.minimum.accumulate(sigma) <= c * r)[0]
        return float(r[bad[0] - 1]) if len(bad) else float(r[-1])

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
        if self.is_pinhole:
            return self._project_pinhole(p, jacobian)
        z = p[:, 2]
        valid = finite_rows(p) & (z > MIN_DEPTH_M)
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
        # chain rule written out (3-operand einsum is slow): d(uv)/d(xd) @ d(xd)/d(xy) @ d(xy)/dP
        inv_z = 1.0 / zs
        A = np.empty((len(p), 2, 3))  # d(xd, yd)/d(X, Y, Z)
        A[:, :, 0] = Jd[:, :, 0] * inv_z[:, None]
        A[:, :, 1] = Jd[:, :, 1] * inv_z[:, None]
        A[:, :, 2] = -(Jd[:, :, 0] * xy[:, 0:1] + Jd[:, :, 1] * xy[:, 1:2]) * inv_z[:, None]
        J = np.empty_like(A)
        J[:, 0] = K[0, 0] * A[:, 0] + K[0, 1] * A[:, 1]
        J[:, 1] = K[1, 1] * A[:, 1]
        J[~valid] = 0.0
        return uv, valid, J

    def _project_pinhole(
        self, p: FloatArray, jacobian: bool
    ) -> tuple[FloatArray, BoolArray, FloatArray | None]:
        """:meth:`_project` without distortion, written out (the solver's inner loop: the
        general path spends most of its time on the distortion's bookkeeping)."""
        n = len(p)
        z = p[:, 2]
        valid = finite_rows(p) & (z > MIN_DEPTH_M)
        inv_z = 1.0 / np.where(valid, z, 1.0)
        x = np.where(valid, p[:, 0] * inv_z, 0.0)
        y = np.where(valid, p[:, 1] * inv_z, 0.0)
        K = self.K
        fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
        uv = np.empty((n, 2))
        uv[:, 0] = fx * x + s * y + K[0, 2]
        uv[:, 1] = fy * y + K[1, 2]
        uv[~valid] = np.nan
        if not jacobian:
            return uv, valid, None
        iz = np.where(valid, inv_z, 0.0)
        J = np.zeros((n, 2, 3))
        J[:, 0, 0] = fx * iz
        J[:, 0, 1] = s * iz
        J[:, 0, 2] = -(fx * x + s * y) * iz
        J[:, 1, 1] = fy * iz
        J[:, 1, 2] = -fy * y * iz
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
        can stall on strong distortion); the fisheye model is inverted in theta, safeguarded by
        bisection. Returns NaN rows for pixels the model does not reach (beyond the fold, or past
        90 degrees of a fisheye) and where it does not converge.
        """
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        K = self.K
        with np.errstate(over="ignore", invalid="ignore"):
            # pixels the model cannot reach make Newton diverge; they end as NaN rows
            yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
            xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
            target = np.stack([xd, yd], axis=1)
            if self.is_pinhole:
                return target
            if self.distortion_model == "equidistant":
                return self._undistort_fisheye(target, 3 * iterations)
            return self._undistort_newton(target, iterations)

    def _undistort_newton(self, target: FloatArray, iterations: int) -> FloatArray:
        xy = target.copy()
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
        bad = ~(residual < 1e-8) | ~(np.hypot(xy[:, 0], xy[:, 1]) <= self.max_valid_radius)
        xy[bad] = np.nan
        return xy

    def _undistort_fisheye(self, target: FloatArray, iterations: int) -> FloatArray:
        """Solve theta_d(theta) = |xy_d| for theta in [0, theta_max]; xy = tan(theta) * unit."""
        k1, k2, k3, k4 = self.D

        def theta_d(th: FloatArray) -> FloatArray:
            th2 = th * th
            return th * (1.0 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))

        rd = np.hypot(target[:, 0], target[:, 1])
        th_max = float(np.arctan(self.max_valid_radius))  # pi / 2 when unbounded
        reach = rd <= float(theta_d(np.array([th_max]))[0]) * (1.0 + 1e-12)
        rdr = rd[reach]
        lo, hi = np.zeros_like(rdr), np.full_like(rdr, th_max)
        th = np.clip(rdr, 0.0, th_max)
        for _ in range(iterations):
            f = theta_d(th) - rdr
            lo, hi = np.where(f < 0.0, th, lo), np.where(f > 0.0, th, hi)
            th2 = th * th
            df = 1.0 + th2 * (3 * k1 + th2 * (5 * k2 + th2 * (7 * k3 + th2 * 9 * k4)))
            newton = th - f / np.where(df > 0.0, df, 1.0)
            # theta_d is increasing on [0, theta_max]: keep Newton inside the bracket (bisect
            # otherwise); once nearly converged, take the last Newton step as it is
            near = np.abs(f) <= 1e-14 * np.maximum(1.0, rdr)
            inside = (newton >= lo) & (newton <= hi)
            th = np.where(inside | near, newton, 0.5 * (lo + hi))
            if near.all():
                break
        ok = np.abs(theta_d(th) - rdr) <= 1e-12 * np.maximum(1.0, rdr)
        scale = np.where(rdr > 1e-300, np.tan(th) / np.where(rdr > 1e-300, rdr, 1.0), 1.0)
        xy = np.full_like(target, np.nan)
        xy[reach] = np.where(ok[:, None], target[reach] * scale[:, None], np.nan)
        return xy

    def unproject(self, uv_px: ArrayLike) -> FloatArray:
        """Unit viewing rays (N, 3) in the camera optical frame through pixels (N, 2)."""
        xy = self.undistort(uv_px)
        rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    @cached_property
    def max_view_angle_rad(self) -> float:
        """Largest angle between the optical axis and the ray through any image border pixel.

        When border pixels lie beyond what the lens model can reach (past the fold of its
        polynomial), the widest ray that projects into the image is the one at the fold.
        """
        w, h = self.width, self.height
        n = 64
        u = np.concatenate(
            [np.linspace(-0.5, w - 0.5, n)] * 2 + [np.full(n, -0.5), np.full(n, w - 0.5)]
        )
        v = np.concatenate(
            [np.full(n, -0.5), np.full(n, h - 0.5)] + [np.linspace(-0.5, h - 0.5, n)] * 2
        )
        rays = self.unproject(np.stack([u, v], axis=1))
        reached = np.isfinite(rays).all(axis=1)
        angle = 0.0
        if reached.any():
            angle = float(np.arccos(np.clip(rays[reached, 2].min(), -1.0, 1.0)))
        if not reached.all():
            # border pixels beyond the fold of the lens model: the widest ray that still projects
            # into the image is the one at the fold, max_valid_radius (pi / 2 when unbounded)
            angle = max(angle, float(np.arctan(self.max_valid_radius)))
        return angle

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

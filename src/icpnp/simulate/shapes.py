"""Object and background shapes for the simulator, built from ray-castable primitives.

Every builder returns a :class:`~icpnp.simulate.raycast.Scene` in the world frame, given the pose
``T_world_body`` of the shape's body frame (x forward, y left, z up, origin on the ground under the
shape's centre). Sizes are in metres.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from icpnp.simulate.raycast import Box, Cylinder, Ellipsoid, Scene

FloatArray = NDArray[np.float64]


def _box(
    T: FloatArray, center: tuple[float, float, float], half: tuple[float, float, float]
) -> Box:
    R = T[:3, :3]
    return Box(R @ np.asarray(center) + T[:3, 3], R, np.asarray(half, float))


def _cyl(
    T: FloatArray,
    base: tuple[float, float, float],
    axis: tuple[float, float, float],
    length: float,
    radius: float,
) -> Cylinder:
    R = T[:3, :3]
    return Cylinder(R @ np.asarray(base) + T[:3, 3], R @ np.asarray(axis, float), length, radius)


def _ell(
    T: FloatArray, center: tuple[float, float, float], radii: tuple[float, float, float]
) -> Ellipsoid:
    R = T[:3, :3]
    return Ellipsoid(R @ np.asarray(center) + T[:3, 3], R, np.asarray(radii, float))


def jackal(T_world_body: FloatArray, instance: int) -> Scene:
    """A Clearpath-Jackal-sized UGV: 0.508 x 0.430 x 0.250 m body, four wheels, a sensor mast."""
    T = T_world_body
    s = Scene()
    s.add(_box(T, (0.0, 0.0, 0.185), (0.254, 0.215, 0.125)), instance, 0.25)
    for x in (-0.131, 0.131):
        for y, ay in ((0.215, 1.0), (-0.215, -1.0)):
            s.add(_cyl(T, (x, y, 0.098), (0.0, ay, 0.0), 0.045, 0.098), instance, 0.08)
    s.add(_box(T, (-0.06, 0.0, 0.43), (0.045, 0.045, 0.12)), instance, 0.6)
    s.add(_cyl(T, (-0.06, 0.0, 0.55), (0.0, 0.0, 1.0), 0.07, 0.052), instance, 0.15)
    s.add(_box(T, (0.16, 0.0, 0.335), (0.05, 0.12, 0.025)), instance, 0.7)
    return s


def car(T_world_body: FloatArray, instance: int) -> Scene:
    """A compact car: 4.4 x 1.8 m lower body, a 2.3 m cabin, 1.5 m tall, on four wheels."""
    T = T_world_body
    s = Scene()
    s.add(_box(T, (0.0, 0.0, 0.70), (2.2, 0.9, 0.38)), instance, 0.45)
    s.add(_box(T, (-0.25, 0.0, 1.28), (1.15, 0.78, 0.22)), instance, 0.3)
    for x in (-1.35, 1.35):
        for y, ay in ((0.7, 1.0), (-0.7, -1.0)):
            s.add(_cyl(T, (x, y, 0.33), (0.0, ay, 0.0), 0.22, 0.33), instance, 0.05)
    return s


def person(T_world_body: FloatArray, instance: int) -> Scene:
    """A 1.76 m standing person: legs, torso, arms and head."""
    T = T_world_body
    s = Scene()
    for y in (-0.1, 0.1):
        s.add(_cyl(T, (0.0, y, 0.0), (0.0, 0.0, 1.0), 0.9, 0.075), instance, 0.2)
    s.add(_ell(T, (0.0, 0.0, 1.2), (0.14, 0.21, 0.34)), instance, 0.55)
    for y in (-0.26, 0.26):
        s.add(_cyl(T, (0.0, y, 0.82), (0.0, 0.0, 1.0), 0.62, 0.05), instance, 0.55)
    s.add(_cyl(T, (0.0, 0.0, 1.48), (0.0, 0.0, 1.0), 0.1, 0.05), instance, 0.6)
    s.add(_ell(T, (0.0, 0.0, 1.66), (0.1, 0.09, 0.12)), instance, 0.65)
    return s


def tree(
    position_xy: tuple[float, float], trunk_radius: float, height: float, instance: int
) -> Scene:
    """A tree: a vertical trunk and an ellipsoidal canopy on top."""
    x, y = position_xy
    s = Scene()
    s.add(
        Cylinder(np.array([x, y, 0.0]), np.array([0.0, 0.0, 1.0]), height, trunk_radius),
        instance,
        0.35,
    )
    s.add(
        Ellipsoid(np.array([x, y, height + 0.8]), np.eye(3), np.array([1.4, 1.4, 1.6])),
        instance,
        0.3,
    )
    return s


def pole(position_xy: tuple[float, float], radius: float, height: float, instance: int) -> Scene:
    """A street pole: a thin vertical cylinder with a lamp arm at the top."""
    x, y = position_xy
    s = Scene()
    s.add(
        Cylinder(np.array([x, y, 0.0]), np.array([0.0, 0.0, 1.0]), height, radius), instance, 0.55
    )
    s.add(
        Box(np.array([x, y, height - 0.1]), np.eye(3), np.array([0.6, 0.08, 0.06])), instance, 0.7
    )
    return s


def building(
    T_world_body: FloatArray, size: tuple[float, float, float], instance: int, albedo: float
) -> Scene:
    """A building: a box ``size`` = (depth, width, height) m standing on the ground, and a
    darker roof slab that overhangs it a little (a second roof line)."""
    d, w, h = size
    s = Scene()
    s.add(_box(T_world_body, (0.0, 0.0, h / 2), (d / 2, w / 2, h / 2)), instance, albedo)
    s.add(
        _box(T_world_body, (0.0, 0.0, h + 0.15), (d / 2 + 0.3, w / 2 + 0.3, 0.15)),
        instance,
        0.5 * albedo,
    )
    return s


SHAPES: dict[str, Callable[[FloatArray, int], Scene]] = {
    "jackal": jackal,
    "car": car,
    "person": person,
}
"""Object shapes by name, as the simulator's ``object`` option accepts them."""

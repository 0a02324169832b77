"""icpnp: targetless lidar-camera extrinsic calibration from object masks (ICPnP).

Public API::

    import icpnp
    dataset = icpnp.load_dataset("DATA")
    result = icpnp.calibrate(dataset)            # T_init=None: nominal mounting
    result.T_cam_lidar                           # (4, 4): p_cam = T_cam_lidar @ p_lidar
    rig = icpnp.calibrate_rig(icpnp.load_rig("DRIVE", boxes="boxes/").datasets)  # K cameras

Conventions: ``T_<to>_<from>`` maps points of frame ``<from>`` into ``<to>``; the lidar frame is
x forward, y left, z up; the camera optical frame is x right, y down, z forward; quaternions are
``quat_xyzw``.
"""

from __future__ import annotations

__version__ = "0.1.0"

from icpnp.calibrate import calibrate, solve
from icpnp.camera import Camera
from icpnp.config import CalibrationConfig
from icpnp.dataset import Dataset, Frame, load_dataset
from icpnp.dataset.extrinsic import read_extrinsic, write_extrinsic
from icpnp.dataset.links import CameraLink
from icpnp.dataset.rigs import load_rig
from icpnp.errors import CalibrationError, ConfigError, DatasetError, IcpnpError
from icpnp.result import CalibrationResult
from icpnp.rig import RigResult, calibrate_rig

__all__ = [
    "CalibrationConfig",
    "CalibrationError",
    "CalibrationResult",
    "Camera",
    "CameraLink",
    "ConfigError",
    "Dataset",
    "DatasetError",
    "Frame",
    "IcpnpError",
    "RigResult",
    "__version__",
    "calibrate",
    "calibrate_rig",
    "load_dataset",
    "load_rig",
    "read_extrinsic",
    "solve",
    "write_extrinsic",
]

"""AirSim's wire values <-> the package's conventions (pure: no msgpack, no ROS).

AirSim (and the AerialVLN / OpenFly simulators built on it) speaks NED: x north, y east, z down,
body FRD, quaternions as {w_val, x_val, y_val, z_val}; the package is ENU / body FLU, yaw CCW
from east. Poses travel as the dicts of AirSim's MSGPACK_DEFINE_MAP structs.

Uncompressed Scene images are raw pixel bytes whose channel order differs between AirSim
builds (AerialVLN's own client tells users to check it): BGR in most, RGB in some, and 4 bytes a
pixel in old ones. The order is therefore a parameter, and a buffer whose size matches neither
3 nor 4 channels is an error, never a guess.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from msg_adapters.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu

Vec3 = tuple[float, float, float]
CHANNEL_ORDERS = ("bgr", "rgb")
#: Coordinates of an episode file: AirSim's NED world (AerialVLN's files) or ENU (this package's exports).
EPISODE_FRAMES = ("ned", "enu")
SCENE = 0  # AirSim ImageType.Scene


class AirSimFormatError(ValueError):
    """An AirSim answer that does not have the shape the API documents."""


def _vector(d: Any, keys: tuple[str, ...], what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(d[k]) for k in keys)
    except (KeyError, TypeError, ValueError) as exc:
        raise AirSimFormatError(f"{what} is not an AirSim {'/'.join(keys)} map: {d!r:.120}") from exc
    if not all(math.isfinite(v) for v in values):
        raise AirSimFormatError(f"{what} has non-finite values: {values}")
    return values


def pose_to_airsim(position_enu: Vec3, yaw_enu: float) -> dict[str, dict[str, float]]:
    """An AirSim Pose (NED position, level attitude with the given heading)."""
    x, y, z = enu_to_ned(tuple(float(v) for v in position_enu))
    half = 0.5 * yaw_enu_to_ned(yaw_enu)
    return {"position": {"x_val": x, "y_val": y, "z_val": z},
            "orientation": {"w_val": math.cos(half), "x_val": 0.0, "y_val": 0.0, "z_val": math.sin(half)}}


def pose_from_airsim(pose: Any) -> tuple[Vec3, float]:
    """(ENU position, ENU yaw) of an AirSim Pose map; roll and pitch are ignored (a level camera)."""
    if not isinstance(pose, dict):
        raise AirSimFormatError(f"pose is not a map: {pose!r:.120}")
    position = ned_to_enu(_vector(pose.get("position"), ("x_val", "y_val", "z_val"), "pose.position"))
    w, x, y, z = _vector(pose.get("orientation"), ("w_val", "x_val", "y_val", "z_val"), "pose.orientation")
    yaw_ned = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return position, yaw_ned_to_enu(yaw_ned)


def scene_request(camera: str) -> dict[str, Any]:
    """An ImageRequest for the uncompressed Scene image of `camera`."""
    return {"camera_name": str(camera), "image_type": SCENE, "pixels_as_float": False, "compress": False}


def scene_to_rgb(response: Any, channel_order: str) -> np.ndarray:
    """H x W x 3 uint8 RGB from an uncompressed Scene ImageResponse map."""
    if channel_order not in CHANNEL_ORDERS:
        raise ValueError(f"channel_order must be one of {CHANNEL_ORDERS}, got {channel_order!r}")
    if not isinstance(response, dict):
        raise AirSimFormatError(f"image response is not a map: {response!r:.120}")
    data = response.get("image_data_uint8")
    try:
        width, height = int(response["width"]), int(response["height"])
    except (KeyError, TypeError, ValueError) as exc:
        raise AirSimFormatError("image response has no width / height") from exc
    if not isinstance(data, (bytes, bytearray)) or not data or width <= 0 or height <= 0:
        message = response.get("message", "")
        raise AirSimFormatError(f"empty image ({width}x{height}, {len(data or b'')} bytes){': ' + message if message else ''}"
                                " — is the camera name right?")
    channels, rest = divmod(len(data), width * height)
    if rest or channels not in (3, 4):
        raise AirSimFormatError(f"image of {len(data)} bytes is not {width}x{height} with 3 or 4 channels")
    pixels = np.frombuffer(bytes(data), np.uint8).reshape(height, width, channels)[:, :, :3]
    return np.ascontiguousarray(pixels[:, :, ::-1] if channel_order == "bgr" else pixels)


def rgb_to_scene(rgb: np.ndarray, channel_order: str) -> dict[str, Any]:
    """The ImageResponse map an AirSim server sends for `rgb` (the stand-in server in the tests)."""
    pixels = rgb[:, :, ::-1] if channel_order == "bgr" else rgb
    return {"image_data_uint8": np.ascontiguousarray(pixels).tobytes(), "image_data_float": [],
            "width": int(rgb.shape[1]), "height": int(rgb.shape[0]), "image_type": SCENE,
            "pixels_as_float": False, "compress": False, "message": "", "time_stamp": 0,
            "camera_position": {"x_val": 0.0, "y_val": 0.0, "z_val": 0.0},
            "camera_orientation": {"w_val": 1.0, "x_val": 0.0, "y_val": 0.0, "z_val": 0.0}}

"""sensor_msgs/Image and CompressedImage <-> H x W x 3 uint8 RGB arrays, without cv_bridge.

Messages are duck-typed (.height .width .encoding .step .is_bigendian .data), so the decoders
work on rclpy messages, rosbags messages and test doubles alike; sensor_msgs is imported only
when a message is built. Every malformed input raises ImageError saying what was wrong.

rgb8 frames are returned as zero-copy views of `msg.data` (rows may be strided by `step`);
other encodings go through one cv2 conversion into a fresh contiguous array.
"""
from __future__ import annotations

import io
import operator
import warnings
from typing import Any

import cv2
import numpy as np
from PIL import Image as PILImage

#: Largest accepted width or height; bigger headers are treated as corrupt rather than allocated.
MAX_DIMENSION = 8192

# encoding -> (channels, bytes per channel, cv2 conversion to RGB or None when already RGB)
_ENCODINGS: dict[str, tuple[int, int, int | None]] = {
    "rgb8": (3, 1, None),
    "bgr8": (3, 1, cv2.COLOR_BGR2RGB),
    "rgba8": (4, 1, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, 1, cv2.COLOR_BGRA2RGB),
    "mono8": (1, 1, cv2.COLOR_GRAY2RGB),
    "mono16": (1, 2, cv2.COLOR_GRAY2RGB),
}
ENCODINGS = tuple(_ENCODINGS)

# RGB -> each encoding, for building messages (mono uses luminance; gray input stays exact).
_FROM_RGB: dict[str, int | None] = {
    "rgb8": None,
    "bgr8": cv2.COLOR_RGB2BGR,
    "rgba8": cv2.COLOR_RGB2RGBA,
    "bgra8": cv2.COLOR_RGB2BGRA,
    "mono8": cv2.COLOR_RGB2GRAY,
    "mono16": cv2.COLOR_RGB2GRAY,
}
_COMPRESSED_FORMATS = ("JPEG", "PNG")


class ImageError(ValueError):
    """An image message that cannot be decoded into an RGB frame."""


def _as_int(value: Any, field: str) -> int:
    try:
        return operator.index(value)
    except TypeError:
        raise ImageError(f"{field} must be an integer, got {type(value).__name__}") from None


def _as_bytes_view(data: Any) -> np.ndarray:
    """msg.data (array.array, bytes, bytearray, memoryview, ndarray) as a flat uint8 view."""
    try:
        view = memoryview(data)
    except TypeError:
        raise ImageError(f"data must be a bytes-like buffer, got {type(data).__name__}") from None
    if not view.c_contiguous:
        raise ImageError("data buffer must be contiguous")
    return np.frombuffer(view.cast("B"), dtype=np.uint8)


def _check_dimensions(height: int, width: int, max_pixels: int | None) -> None:
    if height <= 0 or width <= 0:
        raise ImageError(f"empty image: {width}x{height}")
    if height > MAX_DIMENSION or width > MAX_DIMENSION:
        raise ImageError(f"image {width}x{height} exceeds the {MAX_DIMENSION}x{MAX_DIMENSION} limit")
    if max_pixels is not None and height * width > max_pixels:
        raise ImageError(f"image {width}x{height} exceeds the limit of {max_pixels} pixels")


def image_to_rgb(msg: Any, max_pixels: int | None = None) -> np.ndarray:
    """Decode a sensor_msgs/Image into an H x W x 3 uint8 RGB array.

    Supports rgb8, bgr8, rgba8, bgra8 (alpha dropped), mono8 and mono16 (replicated to three
    channels; mono16 keeps its high byte, honouring `is_bigendian`). Rows are read `step`
    bytes apart; `data` must hold exactly `step * height` bytes. Images larger than
    `max_pixels` (height x width) are refused before their data is touched.
    """
    try:
        encoding = msg.encoding
        height, width, step = msg.height, msg.width, msg.step
        is_bigendian, data = msg.is_bigendian, msg.data
    except AttributeError as exc:
        raise ImageError(f"not an Image message: {exc}") from None
    if not isinstance(encoding, str) or encoding.lower() not in _ENCODINGS:
        raise ImageError(f"unsupported encoding {encoding!r}; supported: {', '.join(ENCODINGS)}")
    channels, depth, conversion = _ENCODINGS[encoding.lower()]
    height, width, step = _as_int(height, "height"), _as_int(width, "width"), _as_int(step, "step")
    _check_dimensions(height, width, max_pixels)
    row_bytes = width * channels * depth
    if step < row_bytes:
        raise ImageError(f"step {step} is smaller than one {encoding} row of width {width} ({row_bytes} bytes)")
    buffer = _as_bytes_view(data)
    if buffer.size == 0:
        raise ImageError("image has no data")
    expected = step * height
    if buffer.size != expected:
        problem = "truncated" if buffer.size < expected else "too long"
        raise ImageError(f"data {problem}: {buffer.size} bytes, expected step*height = {step}*{height} = {expected}")
    if depth == 1:
        dtype = np.dtype(np.uint8)
    else:
        dtype = np.dtype(">u2" if is_bigendian else "<u2")
    shape = (height, width, channels) if channels > 1 else (height, width)
    strides = (step, channels * depth, depth) if channels > 1 else (step, depth)
    pixels = np.ndarray(shape, dtype=dtype, buffer=buffer, strides=strides)
    if depth == 2:
        pixels = (pixels >> 8).astype(np.uint8)
    if conversion is None:
        return pixels
    return cv2.cvtColor(pixels, conversion)


def _image_size(data: bytes) -> tuple[str, int, int]:
    """(format, width, height) read from the header only, so huge claims are never decoded."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # PIL's DecompressionBombWarning: we check size ourselves
            with PILImage.open(io.BytesIO(data)) as header:
                return str(header.format), int(header.width), int(header.height)
    except PILImage.DecompressionBombError as exc:
        raise ImageError(f"compressed image exceeds the {MAX_DIMENSION}x{MAX_DIMENSION} limit: {exc}") from None
    except Exception as exc:  # PIL raises many types for garbage; all mean "not an image"
        raise ImageError(f"compressed data is not a readable image: {exc}") from None


def compressed_to_rgb(msg: Any, max_pixels: int | None = None) -> np.ndarray:
    """Decode a sensor_msgs/CompressedImage (JPEG or PNG, any colour type) to H x W x 3 RGB.

    The size is read from the header, so an image larger than `max_pixels` is refused
    before anything is decoded.
    """
    try:
        buffer = _as_bytes_view(msg.data)
    except AttributeError:
        raise ImageError("not a CompressedImage message: it has no data") from None
    if buffer.size == 0:
        raise ImageError("compressed image has no data")
    raw = buffer.tobytes()
    kind, width, height = _image_size(raw)
    if kind not in _COMPRESSED_FORMATS:
        raise ImageError(f"unsupported compressed format {kind}; supported: jpeg, png")
    _check_dimensions(height, width, max_pixels)
    # libjpeg fills a cut-off JPEG with grey and warns; the missing end-of-image marker tells.
    if kind == "JPEG" and not raw.rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise ImageError("JPEG data truncated: no end-of-image marker")
    bgr = cv2.imdecode(buffer, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ImageError(f"{kind} data could not be decoded (corrupt or truncated)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def downscale(rgb: np.ndarray, max_side: int) -> np.ndarray:
    """`rgb` shrunk (area interpolation, aspect kept) so its longer side is at most `max_side`.

    Smaller images, and `max_side` <= 0, come back unchanged (not copied).
    """
    height, width = rgb.shape[:2]
    scale = max_side / max(height, width)
    if max_side <= 0 or scale >= 1.0:
        return rgb
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def _header(stamp: Any, frame_id: str) -> Any:
    from std_msgs.msg import Header

    header = Header(frame_id=frame_id)
    if stamp is not None:
        header.stamp = stamp
    return header


def _rgb_array(arr: Any) -> np.ndarray:
    array = np.asarray(arr)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3:
        raise ImageError(f"expected an H x W x 3 uint8 RGB array, got {array.dtype} {array.shape}")
    _check_dimensions(array.shape[0], array.shape[1], None)
    return array


def rgb_to_image(arr: Any, stamp: Any = None, frame_id: str = "camera", encoding: str = "rgb8") -> Any:
    """Build a sensor_msgs/Image from an H x W x 3 uint8 RGB array (little-endian, no padding).

    `stamp` is a builtin_interfaces/Time or None; mono encodings store luminance (mono16
    scaled by 257 so full white stays 65535).
    """
    from sensor_msgs.msg import Image

    if encoding not in _FROM_RGB:
        raise ImageError(f"unsupported encoding {encoding!r}; supported: {', '.join(ENCODINGS)}")
    rgb = _rgb_array(arr)
    conversion = _FROM_RGB[encoding]
    pixels = np.ascontiguousarray(rgb if conversion is None else cv2.cvtColor(rgb, conversion))
    if encoding == "mono16":
        pixels = pixels.astype("<u2") * np.uint16(257)
    msg = Image(header=_header(stamp, frame_id), height=rgb.shape[0], width=rgb.shape[1], encoding=encoding)
    msg.is_bigendian = 0
    msg.step = rgb.shape[1] * _ENCODINGS[encoding][0] * _ENCODINGS[encoding][1]
    msg.data = pixels.tobytes()
    return msg


def rgb_to_compressed(arr: Any, stamp: Any = None, frame_id: str = "camera", fmt: str = "jpeg", quality: int = 90) -> Any:
    """Build a sensor_msgs/CompressedImage (jpeg or png) from an H x W x 3 uint8 RGB array."""
    from sensor_msgs.msg import CompressedImage

    extensions = {"jpeg": ".jpg", "png": ".png"}
    if fmt not in extensions:
        raise ImageError(f"unsupported compressed format {fmt!r}; supported: jpeg, png")
    bgr = cv2.cvtColor(_rgb_array(arr), cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else []
    ok, encoded = cv2.imencode(extensions[fmt], bgr, params)
    if not ok:
        raise ImageError(f"cv2 could not encode {fmt}")
    return CompressedImage(header=_header(stamp, frame_id), format=fmt, data=encoded.tobytes())

"""Image / CompressedImage <-> RGB arrays on real sensor_msgs messages from the installed wheels."""
import zlib
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CompressedImage, Image

from demo_data import DEMO
from msg_adapters.image import (
    ENCODINGS,
    MAX_DIMENSION,
    ImageError,
    compressed_to_rgb,
    downscale,
    image_to_rgb,
    rgb_to_compressed,
    rgb_to_image,
)

DEMO_FRAME = DEMO / "rgb" / "frame_000.jpg"
RNG = np.random.default_rng(0)


def random_rgb(height=6, width=7):
    return RNG.integers(0, 256, (height, width, 3), dtype=np.uint8)


def gray_rgb(height=6, width=7):
    return np.repeat(RNG.integers(0, 256, (height, width, 1), dtype=np.uint8), 3, axis=2)


def wire(msg, kind=Image):
    """What a subscriber gets: the message serialized to CDR and back."""
    return deserialize_message(serialize_message(msg), kind)


def raw_image(encoding, height, width, step, data, is_bigendian=0):
    msg = Image(height=height, width=width, encoding=encoding, step=step, is_bigendian=is_bigendian)
    msg.data = bytes(data)
    return msg


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_round_trip_every_encoding(encoding):
    source = gray_rgb() if encoding.startswith("mono") else random_rgb()
    msg = wire(rgb_to_image(source, encoding=encoding))
    decoded = image_to_rgb(msg)
    assert decoded.dtype == np.uint8 and decoded.shape == source.shape
    np.testing.assert_array_equal(decoded, source)


def test_rgb8_is_a_zero_copy_view_of_the_message_buffer():
    msg = wire(rgb_to_image(random_rgb(48, 64)))
    decoded = image_to_rgb(msg)
    assert np.shares_memory(decoded, np.frombuffer(msg.data, dtype=np.uint8))


def test_bgr_and_alpha_channel_order():
    pixel = np.array([[[10, 20, 30]]], dtype=np.uint8)
    assert image_to_rgb(raw_image("bgr8", 1, 1, 3, [30, 20, 10])).tolist() == pixel.tolist()
    assert image_to_rgb(raw_image("rgba8", 1, 1, 4, [10, 20, 30, 0])).tolist() == pixel.tolist()
    assert image_to_rgb(raw_image("bgra8", 1, 1, 4, [30, 20, 10, 255])).tolist() == pixel.tolist()


@pytest.mark.parametrize("encoding, channels", [("rgb8", 3), ("bgr8", 3), ("rgba8", 4), ("mono8", 1)])
def test_row_padding_in_step_is_skipped(encoding, channels):
    height, width, pad = 3, 5, 3
    rows = RNG.integers(0, 256, (height, width * channels), dtype=np.uint8)
    padded = np.concatenate([rows, np.full((height, pad), 0xEE, np.uint8)], axis=1)
    decoded = image_to_rgb(wire(raw_image(encoding, height, width, width * channels + pad, padded.tobytes())))
    unpadded = image_to_rgb(raw_image(encoding, height, width, width * channels, rows.tobytes()))
    np.testing.assert_array_equal(decoded, unpadded)


@pytest.mark.parametrize("is_bigendian", [0, 1])
def test_mono16_honours_endianness_and_keeps_the_high_byte(is_bigendian):
    values = np.array([[0x0000, 0x12FF, 0xAB01, 0xFFFF]], dtype=">u2" if is_bigendian else "<u2")
    padded = values.tobytes() + b"\x00\x00"  # one 16-bit word of row padding
    decoded = image_to_rgb(wire(raw_image("mono16", 1, 4, 10, padded, is_bigendian)))
    assert decoded[0, :, 0].tolist() == [0x00, 0x12, 0xAB, 0xFF]
    assert (decoded[..., 0] == decoded[..., 2]).all()


def test_real_aerialvln_frame_through_raw_and_compressed_messages():
    bgr = cv2.imread(str(DEMO_FRAME), cv2.IMREAD_COLOR)
    assert bgr is not None, DEMO_FRAME
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(image_to_rgb(wire(rgb_to_image(rgb, encoding="bgr8"))), rgb)
    jpeg = CompressedImage(format="jpeg", data=DEMO_FRAME.read_bytes())
    np.testing.assert_array_equal(compressed_to_rgb(wire(jpeg, CompressedImage)), rgb)


def test_compressed_png_is_lossless_and_jpeg_close():
    source = random_rgb(16, 24)
    np.testing.assert_array_equal(compressed_to_rgb(wire(rgb_to_compressed(source, fmt="png"), CompressedImage)),
                                  source)
    smooth = np.tile(np.linspace(0, 255, 24, dtype=np.uint8)[None, :, None], (16, 1, 3))
    decoded = compressed_to_rgb(rgb_to_compressed(smooth, fmt="jpeg", quality=95))
    assert np.abs(decoded.astype(int) - smooth).mean() < 3


def test_grayscale_and_alpha_pngs_decode_to_three_channels():
    gray = RNG.integers(0, 256, (5, 6), dtype=np.uint8)
    ok, png = cv2.imencode(".png", gray)
    decoded = compressed_to_rgb(CompressedImage(format="png", data=png.tobytes()))
    assert decoded.shape == (5, 6, 3) and (decoded[..., 1] == gray).all()
    ok, png = cv2.imencode(".png", np.dstack([gray, gray, gray, gray]))
    assert compressed_to_rgb(CompressedImage(format="png", data=png.tobytes())).shape == (5, 6, 3)


def test_rosbags_style_numpy_data_is_accepted():
    source = random_rgb()
    msg = rgb_to_image(source)
    duck = SimpleNamespace(height=msg.height, width=msg.width, encoding="rgb8", step=msg.step, is_bigendian=0,
                           data=np.frombuffer(msg.data, dtype=np.uint8).copy())
    np.testing.assert_array_equal(image_to_rgb(duck), source)


@pytest.mark.parametrize(
    "msg, message",
    [
        (raw_image("yuv422", 2, 2, 4, bytes(8)), "unsupported encoding"),
        (raw_image("rgb8", 2, 2, 6, bytes(11)), "truncated"),
        (raw_image("rgb8", 2, 2, 6, bytes(13)), "too long"),
        (raw_image("rgb8", 2, 2, 5, bytes(10)), "step 5 is smaller"),
        (raw_image("rgb8", 0, 2, 6, b""), "empty image"),
        (raw_image("rgb8", 2, 2, 6, b""), "no data"),
        (raw_image("mono8", MAX_DIMENSION + 1, 1, 1, bytes(16)), "exceeds"),
        (raw_image("rgb8", 2 ** 31, 2 ** 31, 2 ** 31, bytes(4)), "exceeds"),
        (SimpleNamespace(height=2.5, width=2, encoding="rgb8", step=6, is_bigendian=0, data=bytes(15)), "integer"),
        (SimpleNamespace(height=1, width=1, encoding="rgb8", step=3, is_bigendian=0, data=[1, 2, 3]), "bytes-like"),
        (SimpleNamespace(height=1, width=1), "not an Image"),
    ],
)
def test_malformed_images_raise_a_clear_image_error(msg, message):
    with pytest.raises(ImageError, match=message):
        image_to_rgb(msg)


def _png_header_claiming(width, height):
    ok, png = cv2.imencode(".png", np.zeros((1, 1, 3), np.uint8))
    data = bytearray(png.tobytes())
    data[16:24] = width.to_bytes(4, "big") + height.to_bytes(4, "big")  # IHDR width, height
    data[29:33] = zlib.crc32(bytes(data[12:29])).to_bytes(4, "big")  # IHDR CRC over type + body
    return bytes(data)


@pytest.mark.parametrize(
    "data, message",
    [
        (b"", "no data"),
        (b"definitely not an image", "not a readable image"),
        (DEMO_FRAME.read_bytes()[:2000], "truncated"),
        (rgb_to_compressed(random_rgb(32, 32), fmt="png").data.tobytes()[:60], "could not be decoded"),
        (_png_header_claiming(100_000, 100_000), "exceeds"),
        (_png_header_claiming(MAX_DIMENSION + 1, 2), "exceeds"),
        (cv2.imencode(".bmp", np.zeros((4, 4, 3), np.uint8))[1].tobytes(), "unsupported compressed format"),
    ],
)
def test_malformed_compressed_images_raise_a_clear_image_error(data, message):
    with pytest.raises(ImageError, match=message):
        compressed_to_rgb(CompressedImage(format="jpeg", data=data))


def test_rgb_to_image_rejects_non_rgb_arrays_and_unknown_encodings():
    with pytest.raises(ImageError):
        rgb_to_image(np.zeros((4, 4), np.uint8))
    with pytest.raises(ImageError):
        rgb_to_image(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ImageError):
        rgb_to_image(np.zeros((4, 4, 3), np.uint8), encoding="yuv422")


_BYTES_PER_PIXEL = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "mono16": 2}


@st.composite
def _fields(draw):
    """Random header fields; half the time sized consistently (possibly off by a few bytes)."""
    encoding = draw(st.sampled_from([*ENCODINGS, "", "RGB8", "yuv422", "bayer_rggb8", "16UC1", "\x00"]))
    height = draw(st.one_of(st.integers(-5, 24), st.sampled_from([2 ** 31 - 1, 2 ** 32 - 1, MAX_DIMENSION + 1])))
    width = draw(st.one_of(st.integers(-5, 24), st.sampled_from([2 ** 31 - 1, 2 ** 32 - 1])))
    if draw(st.booleans()) and 0 < height <= 24 and 0 < width <= 24:
        step = width * _BYTES_PER_PIXEL.get(encoding.lower(), 3) + draw(st.integers(-2, 5))
        size = max(step * height + draw(st.sampled_from([0, 0, 0, -1, 1, -step])), 0)
        data = draw(st.binary(min_size=size, max_size=size))
    else:
        step = draw(st.one_of(st.integers(-5, 200), st.sampled_from([2 ** 32 - 1])))
        data = draw(st.binary(max_size=600))
    return {"height": height, "width": width, "step": step, "encoding": encoding,
            "is_bigendian": draw(st.integers(0, 1)), "data": data}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_fields())
def test_fuzz_random_image_fields_only_ever_raise_image_error(fields):
    msg = Image(height=max(fields["height"], 0), width=max(fields["width"], 0), step=max(fields["step"], 0),
                encoding=fields["encoding"], is_bigendian=fields["is_bigendian"])
    msg.data = fields["data"]
    for candidate in (msg, SimpleNamespace(**fields)):  # duck-typed: negatives get through too
        try:
            rgb = image_to_rgb(candidate)
        except ImageError:
            continue
        assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3
        assert rgb.shape[:2] == (candidate.height, candidate.width)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400), st.integers(0, 3))
def test_fuzz_corrupted_compressed_data_only_ever_raises_image_error(noise, mode):
    base = rgb_to_compressed(random_rgb(8, 8), fmt="jpeg" if mode % 2 else "png").data.tobytes()
    data = [noise, base[: len(noise)] + noise, base[:16] + noise, noise + base][mode]
    try:
        rgb = compressed_to_rgb(CompressedImage(format="jpeg", data=data))
    except ImageError:
        return
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3


def test_max_pixels_refuses_large_images_before_decoding():
    frame = random_rgb(40, 50)
    assert image_to_rgb(rgb_to_image(frame), max_pixels=2000).shape == (40, 50, 3)
    with pytest.raises(ImageError, match="limit of 1999 pixels"):
        image_to_rgb(rgb_to_image(frame), max_pixels=1999)
    # the compressed size comes from the header: a bogus body is never decoded
    jpeg = rgb_to_compressed(frame)
    assert compressed_to_rgb(jpeg, max_pixels=2000).shape == (40, 50, 3)
    with pytest.raises(ImageError, match="limit of 1999 pixels"):
        compressed_to_rgb(jpeg, max_pixels=1999)


def test_downscale_keeps_aspect_and_leaves_small_frames_alone():
    frame = random_rgb(480, 640)
    small = downscale(frame, 224)
    assert small.shape == (168, 224, 3) and small.dtype == np.uint8
    assert downscale(small, 224) is small and downscale(frame, 0) is frame

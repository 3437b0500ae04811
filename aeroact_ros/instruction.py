"""Validation of instruction messages taken as raw CDR bytes (std_msgs/String).

Why raw: rclpy decodes a String whose bytes are not UTF-8 *leniently* — invalid sequences
become U+FFFD and the callback never learns the text was corrupt (measured with the Jazzy
wheels; see tests/test_safety.py). A bag or a C++ publisher can carry such bytes, and a
garbled instruction must not start a flight, so the navigator subscribes raw and decodes
strictly here. Pure Python, no rclpy.
"""
from __future__ import annotations

import struct

_HEADER = 4  # CDR encapsulation: 2-byte representation id + 2 option bytes
_REPRESENTATIONS = {b"\x00\x00": ">", b"\x00\x01": "<"}  # CDR_BE, CDR_LE (XCDR1 plain)


class InstructionError(ValueError):
    """An instruction that is refused; the message says why (it goes to the log and the state)."""


def cdr_string(raw: bytes) -> bytes:
    """The payload of a serialized std_msgs/String (without its terminating NUL)."""
    if len(raw) < _HEADER + 4:
        raise InstructionError(f"truncated String message ({len(raw)} bytes)")
    order = _REPRESENTATIONS.get(bytes(raw[:2]))
    if order is None:
        raise InstructionError(f"unsupported CDR representation {bytes(raw[:2]).hex()}")
    (length,) = struct.unpack_from(order + "I", raw, _HEADER)
    end = _HEADER + 4 + length
    if length == 0 or end > len(raw) or raw[end - 1] != 0:
        raise InstructionError(f"malformed String message (length field {length}, {len(raw)} bytes)")
    return bytes(raw[_HEADER + 4:end - 1])


def decode_instruction(raw: bytes, max_chars: int) -> str:
    """The stripped instruction text, or InstructionError: not UTF-8, empty, or over `max_chars`.

    Oversized text is rejected rather than truncated: cutting an instruction can change what it
    asks for ("... and land" lost), which is worse than not flying.
    """
    if len(raw) > _HEADER + 4 + 4 * max_chars + 1:  # more bytes than max_chars UTF-8 characters can take
        raise InstructionError(f"instruction of {len(raw)} bytes exceeds {max_chars} characters")
    payload = cdr_string(raw)
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        bad = payload[exc.start:exc.start + 4]
        raise InstructionError(f"instruction is not valid UTF-8 (byte {exc.start}: {bad!r})") from None
    if "\x00" in text:
        raise InstructionError("instruction contains a NUL character")
    text = text.strip()
    if not text:
        raise InstructionError("empty instruction")
    if len(text) > max_chars:
        raise InstructionError(f"instruction of {len(text)} characters exceeds {max_chars}")
    return text

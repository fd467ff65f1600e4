"""The one exception family of the protocol layer.

Every decode function raises exactly one type per protocol (``DynamixelError``,
``MipError``), each with a ``.reason`` from ``REASONS`` and a readable message. Both derive
from ``ProtocolError`` (a ``ValueError``), so a caller can catch either protocol at once.
Builders given out-of-range arguments raise a plain ``ValueError``: that is a programming
error of the caller, not bad bytes on a wire.
"""

from __future__ import annotations

from typing import Literal

Reason = Literal["checksum", "length", "unknown_instruction", "truncated", "header"]
REASONS: tuple[Reason, ...] = ("checksum", "length", "unknown_instruction", "truncated", "header")


class ProtocolError(ValueError):
    """Bytes that are not a valid packet; ``reason`` says which rule they break."""

    def __init__(self, reason: Reason, message: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown reason {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason: Reason = reason
        self.detail = message


class DynamixelError(ProtocolError):
    """A byte string that is not a valid Dynamixel Protocol 1.0 packet."""


class MipError(ProtocolError):
    """A byte string that is not a valid MicroStrain MIP packet (or a known field in it)."""

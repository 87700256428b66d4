"""The run's ``.tlog``: every MAVLink packet that crossed the link, as pymavlink's tools read it
(8-byte big-endian Unix microseconds, then the packet)."""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import BinaryIO

__all__ = ["TlogWriter"]


class TlogWriter:
    """Writes MAVLink packets in the ``.tlog`` format pymavlink reads.

    Parameters
    ----------
    stream:
        A binary file open for writing.
    timestamp_us:
        Returns the record's Unix time in microseconds.
    """

    _HEADER = struct.Struct(">Q")

    def __init__(self, stream: BinaryIO, timestamp_us: Callable[[], int]) -> None:
        self._stream = stream
        self._timestamp_us = timestamp_us

    def write(self, packet: bytes) -> None:
        """Append one packet with the current timestamp."""
        self._stream.write(self._HEADER.pack(self._timestamp_us()) + packet)

    def write_many(self, packets: list[bytes]) -> None:
        """Append packets that crossed at the same moment (one datagram), each with the current timestamp."""
        if packets:
            header = self._HEADER.pack(self._timestamp_us())
            self._stream.write(header + header.join(packets))

    def close(self) -> None:
        """Flush and close the file."""
        self._stream.close()

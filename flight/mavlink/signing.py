"""MAVLink 2 message signing: the key file and the codec's signing state.

A signed frame carries a 13-byte trailer (link id, a 48-bit timestamp in 10 us
units since 2015-01-01, and the first 48 bits of SHA-256 over key, header,
payload, CRC, link id and timestamp).  Timestamps must strictly increase per
``(link id, system, component)``; pymavlink's codec checks both and raises on
failure, which :mod:`flight.mavlink.link` and :mod:`sim_vehicle.messages` count.

Key files (``--signing-key FILE`` on ``flight`` and ``sim-vehicle``):

* exactly 32 bytes: the raw key (PX4 keeps its key this way on the SD card);
* 64 hexadecimal characters (whitespace ignored): the key in hex;
* anything else: a passphrase; the key is SHA-256 of the stripped text, the
  convention of MAVProxy's ``signing setup PASSPHRASE`` and Mission Planner.

Installing the key on the autopilot is a separate, deliberate step over a
trusted link (SETUP_SIGNING, id 256); this module never sends it.
"""

from __future__ import annotations

import hashlib
import string
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from flight.errors import ConfigError

__all__ = ["SIGNING_EPOCH_UNIX_S", "configure_signing", "load_signing_key", "signing_timestamp"]

SIGNING_EPOCH_UNIX_S = 1420070400
"""2015-01-01T00:00:00Z, the origin of MAVLink signing timestamps."""


def load_signing_key(path: Path | str, *, source: str = "--signing-key") -> bytes:
    """The 32-byte secret key from a key file (see the module docstring for the forms).

    Raises
    ------
    ConfigError
        The file cannot be read or is empty.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(source, "", f"cannot read '{path}' ({exc.strerror or exc})",
                          "give a file holding the 32-byte key, its 64 hex digits, or a passphrase") from exc
    if len(data) == 32:
        return data
    text = data.decode("utf-8", errors="replace").strip()
    compact = "".join(text.split())
    if len(compact) == 64 and all(c in string.hexdigits for c in compact):
        return bytes.fromhex(compact)
    if not text:
        raise ConfigError(source, "", f"'{path}' is empty",
                          "write a key, e.g. python -c \"import os,sys; sys.stdout.write(os.urandom(32).hex())\" > key.hex")
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp(unix_s: float | None = None) -> int:
    """A signing timestamp (10 us units since 2015-01-01) for Unix time ``unix_s`` (default now)."""
    now = time.time() if unix_s is None else unix_s
    return int((now - SIGNING_EPOCH_UNIX_S) * 100_000)


def configure_signing(mav: Any, key: bytes, *, link_id: int = 0,
                      allow_unsigned: Callable[[Any, int], bool] | None = None) -> None:
    """Sign every outgoing packet of a pymavlink ``MAVLink`` codec and verify incoming ones.

    ``allow_unsigned(mav, msg_id)`` may accept some unsigned messages (PX4
    accepts an unsigned HEARTBEAT); by default every unsigned or wrongly signed
    packet makes ``decode`` raise, and the codec counts it in
    ``mav.signing.reject_count`` (unsigned) or ``badsig_count`` (bad signature).
    """
    if len(key) != 32:
        raise ValueError(f"a MAVLink signing key has 32 bytes, got {len(key)}")
    signing = mav.signing
    signing.secret_key = key
    signing.sign_outgoing = True
    signing.link_id = link_id
    signing.timestamp = signing_timestamp()
    signing.allow_unsigned_callback = allow_unsigned if allow_unsigned is not None else _reject_unsigned


def _reject_unsigned(mav: Any, msg_id: int) -> bool:
    return False

"""MAVLink 2 message signing: the key file, and switching it on for a pymavlink MAVLink object.

Key file: either exactly 32 raw bytes, or 64 hexadecimal digits (surrounding whitespace and a
trailing newline allowed). Nothing else is accepted: a key is never taken from the command line,
where it would end up in shell history and process lists. MAVProxy and QGroundControl derive the
key from a passphrase as SHA-256(passphrase); to use such a key, store the digest::

    printf %s 'the passphrase' | sha256sum | cut -c1-64 > vessel.key

With a key, every outgoing frame is signed. Incoming frames: by default unsigned (and wrongly
signed) ones are still accepted, so that a signing ground station can talk to a vessel that does
not sign; ``accept_unsigned=False`` refuses them (pymavlink turns them into BAD_DATA, which a
transport drops and counts in ``bad_frames``).

References
----------
MAVLink message signing, https://mavlink.io/en/guide/message_signing.html.
"""

from __future__ import annotations

import string
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["SIGNING_KEY_BYTES", "Signing", "SigningKeyError", "apply_signing", "read_signing_key"]

SIGNING_KEY_BYTES = 32
_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the signing timestamp's origin
_TIMESTAMP_UNITS_PER_S = 100_000  # the timestamp counts 10 microsecond units


class SigningKeyError(ValueError):
    """A signing key file that cannot be used: names the file and what is wrong."""


def read_signing_key(path: str | Path) -> bytes:
    """The 32-byte secret key in ``path`` (32 raw bytes, or 64 hex digits)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"{path}: cannot read the signing key: {exc.strerror}") from None
    if len(data) == SIGNING_KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * SIGNING_KEY_BYTES and all(chr(b) in string.hexdigits for b in text):
        return bytes.fromhex(text.decode("ascii"))
    raise SigningKeyError(
        f"{path}: a signing key file holds {SIGNING_KEY_BYTES} raw bytes or "
        f"{2 * SIGNING_KEY_BYTES} hex digits; this one has {len(data)} bytes"
    )


@dataclass(frozen=True)
class Signing:
    """A signing set-up: the key, the link id stamped on outgoing frames, the incoming policy."""

    key: bytes = field(repr=False)
    link_id: int = 0
    accept_unsigned: bool = True

    def __post_init__(self) -> None:
        if len(self.key) != SIGNING_KEY_BYTES:
            raise ValueError(f"a signing key is {SIGNING_KEY_BYTES} bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id must be in 0..255, got {self.link_id}")


def _accept_any(_mav: mavlink.MAVLink, _msg_id: int) -> bool:
    return True


def apply_signing(mav: mavlink.MAVLink, signing: Signing) -> None:
    """Sign every frame ``mav`` sends from now on; check incoming ones as ``signing`` says."""
    mav.signing.secret_key = signing.key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = signing.link_id
    mav.signing.allow_unsigned_callback = _accept_any if signing.accept_unsigned else None
    mav.signing.timestamp = int((time.time() - _SIGNING_EPOCH_UNIX_S) * _TIMESTAMP_UNITS_PER_S)

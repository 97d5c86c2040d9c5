"""MAVLink 2 message signing: switching it on for a pymavlink MAVLink object.

The key is 32 bytes, read with protocol.scenario.read_signing_key from a file that holds exactly
those 32 raw bytes (the one key format of the project: scenario files, the simulator, the daemon
and ``mission-planner upload --signing-key`` read the same files). A key is never taken from the
command line, where it would end up in shell history and process lists. MAVProxy and
QGroundControl derive the key from a passphrase as SHA-256(passphrase); to use such a key, store
the raw digest::

    python3 -c "import hashlib, sys; sys.stdout.buffer.write(hashlib.sha256(b'passphrase').digest())" > vessel.key

With a key, every outgoing frame is signed. Incoming frames: by default unsigned ones are still
accepted, so that a signing ground station can talk to a vessel that does not sign;
``accept_unsigned=False`` refuses them (on a bare pymavlink object they become BAD_DATA). A
transport (transport.py) judges every frame by its source system instead: a wrong signature is
always dropped and counted, and unsigned frames too from a system that must sign
(``require_signed``).

References
----------
MAVLink message signing, https://mavlink.io/en/guide/message_signing.html.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.scenario import SIGNING_KEY_BYTES

__all__ = ["Signing", "apply_signing"]

_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the signing timestamp's origin
_TIMESTAMP_UNITS_PER_S = 100_000  # the timestamp counts 10 microsecond units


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

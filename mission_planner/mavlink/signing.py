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

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.scenario import SIGNING_KEY_BYTES
from protocol.vocabulary import enable_signing

__all__ = ["Signing", "apply_signing"]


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


def apply_signing(mav: mavlink.MAVLink, signing: Signing) -> None:
    """Sign every frame ``mav`` sends from now on; check incoming ones as ``signing`` says."""
    enable_signing(
        mav, signing.key, link_id=signing.link_id, accept_unsigned=signing.accept_unsigned
    )

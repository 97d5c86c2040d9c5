"""Switching signing on for a pymavlink MAVLink object, and what it does to frames both ways."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import Signing
from mission_planner.mavlink.signing import apply_signing

KEY = bytes(range(32))


def test_signing_checks_its_fields_and_never_prints_the_key():
    with pytest.raises(ValueError, match="a signing key is 32 bytes, got 5"):
        Signing(b"short")
    with pytest.raises(ValueError, match=r"link_id must be in 0\.\.255"):
        Signing(KEY, link_id=256)
    assert KEY.hex() not in repr(Signing(KEY))
    assert repr(KEY) not in repr(Signing(KEY))


def frame(signing: Signing | None) -> bytes:
    mav = mavlink.MAVLink(None, 1, 1)
    if signing is not None:
        apply_signing(mav, signing)
    return mavlink.MAVLink_heartbeat_message(11, 3, 0, 0, 4, 3).pack(mav)


@pytest.mark.parametrize(
    ("sender", "accept_unsigned", "accepted"),
    [
        (Signing(KEY), False, True),
        (None, False, False),
        (Signing(bytes(32)), False, False),
        (None, True, True),
    ],
    ids=["signed", "unsigned-refused", "wrong-key-refused", "unsigned-accepted"],
)
def test_incoming_frames_are_checked_as_configured(sender, accept_unsigned, accepted):
    receiver = mavlink.MAVLink(None)
    receiver.robust_parsing = True
    apply_signing(receiver, Signing(KEY, accept_unsigned=accept_unsigned))

    (msg,) = receiver.parse_buffer(frame(sender))

    assert (msg.get_type() == "HEARTBEAT") is accepted


def test_every_outgoing_frame_is_signed():
    signed = frame(Signing(KEY))

    assert signed[2] & mavlink.MAVLINK_IFLAG_SIGNED
    assert len(signed) == len(frame(None)) + mavlink.MAVLINK_SIGNATURE_BLOCK_LEN

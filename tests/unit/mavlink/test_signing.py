"""Switching signing on for a pymavlink MAVLink object, and what it does to frames both ways."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import Signing
from mission_planner.mavlink.signing import apply_signing
from protocol.vocabulary import signing_timestamp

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


class Wire:
    """A file for MAVLink.send: what was written, frame by frame."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


def test_a_frame_forged_with_another_key_does_not_lock_out_the_genuine_sender():
    # One frame "from the planner" (255/190, link 0) signed with any key and stamped a day
    # ahead: pymavlink took its timestamp as the stream's before it compared the signature, and
    # refused every genuine frame after as an old timestamp (the boat deaf to Hold all).
    boat = mavlink.MAVLink(None)
    boat.robust_parsing = True
    apply_signing(boat, Signing(KEY, accept_unsigned=False))  # as the simulated boats take it
    planner = mavlink.MAVLink(Wire(), 255, 190)
    apply_signing(planner, Signing(KEY))
    forger = mavlink.MAVLink(None, 255, 190)
    apply_signing(forger, Signing(bytes(32)))
    forger.signing.timestamp = planner.signing.timestamp + 86_400 * 100_000
    forged = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(forger)

    assert [m.get_type() for m in boat.parse_buffer(forged)] == ["BAD_DATA"]
    planner.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    (genuine,) = boat.parse_buffer(planner.file.frames[-1])
    assert genuine.get_type() == "HEARTBEAT" and genuine.get_signed()


def test_each_frame_sent_is_stamped_at_least_with_the_wall_clock(monkeypatch):
    # pymavlink added 10 us a frame to the time of its start: a day later a sender was far
    # behind, and a receiver that had rebooted refused its stream as more than a minute old.
    sender = mavlink.MAVLink(Wire(), 255, 190)
    apply_signing(sender, Signing(KEY))
    a_day_later = time.time() + 86_400.0
    monkeypatch.setattr(time, "time", lambda: a_day_later)
    sender.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    frame_timestamp = int.from_bytes(sender.file.frames[-1][-12:-6], "little")
    assert frame_timestamp >= signing_timestamp(a_day_later)
    rebooted = mavlink.MAVLink(None)
    rebooted.robust_parsing = True
    apply_signing(rebooted, Signing(KEY, accept_unsigned=False))  # its clock: a day later too
    (msg,) = rebooted.parse_buffer(sender.file.frames[-1])
    assert msg.get_type() == "HEARTBEAT"

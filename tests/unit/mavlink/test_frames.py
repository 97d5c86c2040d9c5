"""Datagrams into messages: a transport decodes a datagram that is one whole frame without
pymavlink's stream parser, and must give exactly what the stream parser gives, for every kind of
datagram, good or bad."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import Signing
from mission_planner.mavlink.signing import apply_signing
from mission_planner.mavlink.transport import _parse

KEY = bytes(range(1, 33))


def packed(*messages: mavlink.MAVLink_message, signing: Signing | None = None) -> bytes:
    mav = mavlink.MAVLink(None, 1, 1)
    if signing is not None:
        apply_signing(mav, signing)
    frames = b""
    for msg in messages:
        frames += msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
    return frames


REQUEST = mavlink.MAVLink_mission_request_int_message(255, 190, 7, 0)
ACK = mavlink.MAVLink_mission_ack_message(255, 190, 0, 0)
ONE = packed(REQUEST)
TWO = packed(REQUEST, ACK)
SIGNED = packed(REQUEST, signing=Signing(KEY))
BAD_CRC = ONE[:-1] + bytes([ONE[-1] ^ 0xFF])
UNKNOWN_FLAG = ONE[:2] + b"\x02" + ONE[3:]
SIGNED_UNKNOWN_FLAG = SIGNED[:2] + b"\x03" + SIGNED[3:]
MAVLINK1 = REQUEST.pack(mavlink.MAVLink(None, 1, 1), force_mavlink1=True)

CASES = [
    pytest.param([ONE], None, id="one-frame"),
    pytest.param([ONE, ONE], None, id="one-frame-twice"),
    pytest.param([TWO], None, id="two-frames"),
    pytest.param([ONE[:5], ONE[5:]], None, id="split-frame"),
    pytest.param([ONE[:5], ONE[5:] + ONE], None, id="rest-then-a-whole-frame"),
    pytest.param([MAVLINK1], None, id="mavlink1"),
    pytest.param([BAD_CRC, ONE], None, id="bad-crc"),
    pytest.param([UNKNOWN_FLAG, ONE], None, id="unknown-incompat-flag"),
    pytest.param([b"\xfd\x09garbage-that-is-no-frame", ONE], None, id="garbage"),
    pytest.param([SIGNED], Signing(KEY), id="signed-right-key"),
    pytest.param([SIGNED_UNKNOWN_FLAG, SIGNED], Signing(KEY), id="signed-unknown-incompat-flag"),
    pytest.param([SIGNED], Signing(bytes(32), accept_unsigned=False), id="signed-wrong-key"),
    pytest.param([ONE], Signing(KEY, accept_unsigned=False), id="unsigned-refused"),
    pytest.param([ONE], Signing(KEY), id="unsigned-accepted"),
]


def receiver(signing: Signing | None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    if signing is not None:
        apply_signing(mav, signing)
    return mav


def described(msg: mavlink.MAVLink_message) -> tuple:
    if msg.get_type() == "BAD_DATA":
        return ("BAD_DATA", msg.reason, bytes(msg.data))
    return (msg.to_dict(), msg.get_srcSystem(), msg.get_seq(), msg.get_signed())


@pytest.mark.parametrize(("datagrams", "signing"), CASES)
def test_a_datagram_gives_what_the_stream_parser_gives(datagrams, signing):
    ours, theirs = receiver(signing), receiver(signing)

    got = [described(msg) for data in datagrams for msg in _parse(ours, data)]
    expected = [described(msg) for data in datagrams for msg in theirs.parse_buffer(data) or []]

    assert got == expected
    assert got  # every case yields something: a message or BAD_DATA

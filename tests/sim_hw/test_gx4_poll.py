"""The simulated GX4-25's poll commands: bytes in, bytes out (issue: a polled IMU).

Poll IMU data (0x0C, 0x01) and poll estimation-filter data (0x0C, 0x03), as mip_sdk's
commands_3dm defines them: an option selector (1 suppresses the ACK/NACK), a descriptor
list [(descriptor, u16 reserved)], an empty list for the stored format, NACK when there is
none; the data packet goes out on its own after the reply, its fields in the order asked.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omburo.protocol import mip
from omburo.sim_hw.devices.engine import Engine, EngineConfig
from omburo.sim_hw.devices.sensors import ImuModel

THETA = (0.03, -0.02)  # rad: the body's initial pitch, roll (so the angles are not zero)


def _engine() -> Engine:
    state = (THETA[0], THETA[1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    e = Engine(EngineConfig(seed=5, imu=ImuModel.ideal(), initial_state=state))
    e.feed_imu(mip.set_idle(), start=0.0)  # as a polling firmware starts: nothing streams
    e.advance_to(0.02)
    e.take_imu()
    return e


def _exchange(e: Engine, packet: bytes, wait: float = 0.01) -> tuple[bytes, list[mip.MipPacket]]:
    e.feed_imu(packet, start=e.t)
    e.advance_to(e.t + wait)
    raw = e.take_imu()
    dec = mip.StreamDecoder()
    out = dec.feed(raw)
    assert not dec.errors
    return raw, out


def test_poll_filter_data_acks_then_sends_the_fields_in_the_order_asked() -> None:
    e = _engine()
    raw, (ack, data) = _exchange(e, mip.poll_filter_data([0x0E, 0x05]))
    # the reply: the ACK field alone, golden bytes (Fletcher over 75 65 0C 04 04 F1 03 00)
    assert raw.startswith(bytes.fromhex("75 65 0C 04 04 F1 03 00") + mip.fletcher(raw[:8]))
    assert ack.ack == (0x03, 0)
    assert data.descriptor_set == 0x82
    assert [f.descriptor for f in data.fields] == [0x0E, 0x05]
    # filter Euler angles: roll, pitch of the body (sim_hw/devices/sensors.py: +theta2, +theta1 on
    # flat ground), valid flag 1; the body has barely moved in 30 ms (float32 and a few
    # tens of microradians of fall since t = 0: 1e-3 rad is loose)
    roll, pitch, _yaw, valid = struct.unpack(">fffH", data.fields[1].data)
    assert valid == 1
    assert abs(roll - THETA[1]) < 1e-3 and abs(pitch - THETA[0]) < 1e-3


def test_suppressed_ack_sends_only_the_data_packet() -> None:
    e = _engine()
    _, packets = _exchange(e, mip.poll_filter_data([0x05], suppress_ack=True))
    assert [p.descriptor_set for p in packets] == [0x82]


def test_an_empty_list_polls_the_stored_format_and_none_stored_is_a_nack() -> None:
    e = _engine()
    # the factory filter format is Euler angles (sim_hw/devices/gx4.py FACTORY)
    _, (ack, data) = _exchange(e, mip.poll_filter_data())
    assert ack.ack == (0x03, 0) and [f.descriptor for f in data.fields] == [0x05]
    (ok,) = _exchange(e, mip.filter_message_format([]))[1]
    assert ok.ack == (0x0A, 0)
    _, packets = _exchange(e, mip.poll_filter_data())
    assert [p.ack for p in packets] == [(0x03, mip.AckError.INVALID_PARAMETER)]
    # suppressed: a NACK is suppressed too, nothing comes back
    assert _exchange(e, mip.poll_filter_data(suppress_ack=True))[0] == b""


def test_unknown_descriptors_are_ignored() -> None:
    e = _engine()
    _, (_ack, data) = _exchange(e, mip.poll_filter_data([0x42, 0x05]))
    assert [f.descriptor for f in data.fields] == [0x05]


def test_poll_imu_data_gives_the_imu_set_with_gravity() -> None:
    e = _engine()
    _, (ack, data) = _exchange(e, mip.poll_imu_data([0x04, 0x05, 0x0C]))
    assert ack.ack == (0x01, 0) and data.descriptor_set == 0x80
    assert [f.descriptor for f in data.fields] == [0x04, 0x05, 0x0C]
    accel = np.array(struct.unpack(">fff", data.fields[0].data))
    # 1 g of specific force, to within what the unpowered, tilted body's start of a fall
    # adds in 30 ms (its centre of mass accelerates at about g * theta = 0.03 g; measured
    # 0.1 %): 1 %
    assert math.isclose(float(np.linalg.norm(accel)), 1.0, abs_tol=0.01)


def test_polls_are_answered_while_idle_and_nothing_streams_between() -> None:
    e = _engine()
    e.feed_imu(mip.poll_imu_data([0x05], suppress_ack=True), start=e.t)
    e.advance_to(e.t + 0.2)  # 200 ms: a streaming device would have sent 20 packets
    packets = mip.StreamDecoder().feed(e.take_imu())
    assert [p.descriptor_set for p in packets] == [0x80]


@pytest.mark.parametrize("suppress", [False, True])
def test_each_poll_is_answered_with_the_sample_at_the_last_grid_point(suppress: bool) -> None:
    """DCP manual, "Poll Estimation Filter Data" (0x0C, 0x03): each poll is answered at
    once with one 0x82 packet of the asked fields (after an ACK unless suppressed); the
    attitude reported is the grid's last sample (Engine.imu_reading)."""
    e = _engine()
    for k in range(20):  # a poll every 8 ms, as a 125 Hz firmware would
        e.feed_imu(mip.poll_filter_data([0x05, 0x0E], suppress_ack=suppress), start=e.t)
        e.advance_to(0.02 + 0.008 * (k + 1))
        packets = mip.StreamDecoder().feed(e.take_imu())
        assert [p.descriptor_set for p in packets] == [0x0C] * (not suppress) + [0x82]
        fields = {f.descriptor: f for f in packets[-1].fields}
        assert sorted(fields) == [0x05, 0x0E]
        # the reply was packed at the poll's arrival: the grid has moved on by at most the
        # 8 ms since, so the roll read back (float32) is within 1e-3 rad of the latest
        roll = struct.unpack(">f", fields[0x05].data[:4])[0]
        assert abs(roll - e.imu_reading().filter_euler_rpy_rad[0]) < 1e-3


# -- what real firmware sends (sim_hw/devices/gx4.py complete_field, rules P1, P2, S1, B1)

# The published OmBURo firmware's poll: a filter poll whose field ends after the option
# selector 0x05 (bit 0 suppress, bit 2 undefined), no descriptor count.
PAPER_POLL = bytes.fromhex("75 65 0C 03 03 03 05 F4 ED")


def _stored_euler_and_rate(e: Engine) -> None:
    (ok,) = _exchange(e, mip.filter_message_format([(0x05, 1), (0x0E, 1)]))[1]
    assert ok.ack == (0x0A, 0)


def test_the_published_firmwares_short_poll_gets_the_stored_format_and_no_ack() -> None:
    assert mip.fletcher(PAPER_POLL[:-2]) == PAPER_POLL[-2:]  # the vector is well formed
    e = _engine()
    _stored_euler_and_rate(e)
    raw, packets = _exchange(e, PAPER_POLL)
    # one 38-byte 0x82 packet: 4 header, Euler (2 + 12 + 2), rate (2 + 12 + 2), 2 checksum;
    # no ACK/NACK before it (the firmware reads the data packet first)
    assert len(raw) == 38 and [p.descriptor_set for p in packets] == [0x82]
    assert [f.descriptor for f in packets[0].fields] == [0x05, 0x0E]


@pytest.mark.parametrize(
    ("field", "acked"),
    [
        (b"", True),  # no selector, no count: normal reply, stored format (P1)
        (b"\x00", True),  # selector only (P1)
        (b"\x01", False),  # selector only, suppressed (P1, P2)
        (b"\x04", True),  # an undefined bit alone is ignored (P2)
        (b"\xfe", True),
        (b"\xff", False),
        (b"\x05\x00", False),  # the full form of the published poll
    ],
)
def test_short_polls_and_undefined_selector_bits(field: bytes, acked: bool) -> None:
    e = _engine()
    _stored_euler_and_rate(e)
    packet = mip.build_packet(0x0C, [(0x03, field)])
    _, packets = _exchange(e, packet)
    want = ([(0x03, 0)] if acked else []) + [None]
    assert [p.ack for p in packets] == want
    assert [f.descriptor for f in packets[-1].fields] == [0x05, 0x0E]


@given(st.integers(0, 255))
@settings(max_examples=40, deadline=None)
def test_only_bit_0_of_the_selector_decides_the_ack(selector: int) -> None:
    e = _engine()
    packet = mip.build_packet(0x0C, [(0x01, bytes((selector, 1, 0x05, 0, 0)))])
    _, packets = _exchange(e, packet)
    assert [p.descriptor_set for p in packets] == ([0x80] if selector & 1 else [0x0C, 0x80])


def test_a_descriptor_list_shorter_than_its_count_is_still_a_nack() -> None:
    # no default exists for a missing descriptor: the count says 2, one entry follows
    e = _engine()
    packet = mip.build_packet(0x0C, [(0x03, bytes.fromhex("00 02 05 00 00"))])
    _, packets = _exchange(e, packet)
    assert [p.ack for p in packets] == [(0x03, mip.AckError.INVALID_PARAMETER)]


def test_stream_and_baud_reads_ignore_a_value_sent_with_them() -> None:
    e = _engine()
    # S1: read (2) of the filter stream (legacy selector 3) with an enable flag: field
    # length 5 as in the DCP manual's layout; the flag is ignored
    read_stream = mip.build_packet(0x0C, [(0x11, bytes((2, 3, 1)))])
    (reply,) = _exchange(e, read_stream)[1]
    assert reply.ack == (0x11, 0)
    assert reply.field(0x85).data == bytes((3, 0))  # set to idle at start: not enabled
    # B1: read (2) of the baud with a baud value: ignored, the current baud comes back
    read_baud = mip.build_packet(0x0C, [(0x40, bytes((2,)) + (9600).to_bytes(4, "big"))])
    (reply,) = _exchange(e, read_baud)[1]
    assert reply.ack == (0x40, 0)
    assert int.from_bytes(reply.field(0x87).data, "big") == 115200
    # an apply still needs its value: no default for it
    (nack,) = _exchange(e, mip.build_packet(0x0C, [(0x11, bytes((1, 3)))]))[1]
    assert nack.ack == (0x11, mip.AckError.INVALID_PARAMETER)

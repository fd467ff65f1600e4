"""The simulated 3DM-GX4-25, in-process: golden replies, NACKs, settings, stream rates.

Golden vectors: docs/reference/mip-gx4-25.md ("Golden vectors").
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis_budget import examples

from omburo.protocol import mip
from omburo.sim_hw.devices.engine import DeviceFault, Engine, EngineConfig
from omburo.sim_hw.devices.gx4 import packet_timeout_s
from omburo.sim_hw.devices.sensors import ImuModel
from omburo.sim_hw.devices.wire import RX_LINE_CAPACITY


def exchange(e: Engine, packet: bytes, wait: float = 0.01) -> list[mip.MipPacket]:
    e.feed_imu(packet, start=e.t)
    e.advance_to(e.t + wait)
    dec = mip.StreamDecoder()
    out = dec.feed(e.take_imu())
    assert not dec.errors
    return out


def replies(e: Engine, packet: bytes) -> list[mip.MipPacket]:
    return [p for p in exchange(e, packet) if p.descriptor_set < 0x80]


@pytest.fixture
def eng() -> Engine:
    return Engine(EngineConfig(seed=3))


def test_golden_acks(eng: Engine) -> None:
    for cmd, ack in [
        ("75 65 01 02 02 01 E0 C6", "75 65 01 04 04 F1 01 00 D5 6A"),
        ("75 65 01 02 02 02 E1 C7", "75 65 01 04 04 F1 02 00 D6 6C"),
        ("75 65 01 02 02 06 E5 CB", "75 65 01 04 04 F1 06 00 DA 74"),
        ("75 65 0C 02 02 06 F0 F7", "75 65 0C 08 04 F1 06 00 04 83 03 E8 5B F5"),
        ("75 65 0C 02 02 0B F5 FC", "75 65 0C 08 04 F1 0B 00 04 8A 01 F4 71 30"),
    ]:
        eng.feed_imu(bytes.fromhex(cmd), start=eng.t)
        eng.advance_to(eng.t + 0.01)
        assert eng.take_imu() == bytes.fromhex(ack)


def test_device_info_and_descriptors(eng: Engine) -> None:
    (p,) = replies(eng, mip.get_device_info())
    info = p.values()["device_info"]
    assert p.ack == (0x03, 0) and info["model_number"].startswith("6234")
    assert info["model_name"] == "3DM-GX4-25"
    (p,) = replies(eng, mip.get_device_descriptors())
    descs = set(p.values()["descriptors"])
    assert {0x0101, 0x0C08, 0x0C11, 0x8004, 0x8205} <= descs


def test_unknown_command_nack_and_bad_checksum_ignored(eng: Engine) -> None:
    assert eng.take_imu() == b""
    eng.feed_imu(mip.command(0x01, 0x7E), start=eng.t)
    eng.advance_to(eng.t + 0.01)
    assert mip.decode_packet(eng.take_imu()).ack == (0x7E, mip.AckError.UNKNOWN_COMMAND)
    bad = bytearray(mip.ping())
    bad[-1] ^= 0x55
    assert replies(eng, bytes(bad)) == []  # no NACK 2: the device ignores it
    assert eng.imu.stats.ignored_bad_checksum == 1
    (p,) = replies(eng, mip.ping())
    assert p.ack == (0x01, 0)
    # invalid parameters: an unsupported field, decimation 0, a bad stream selector
    for cmd in (
        mip.imu_message_format([(0x06, 10)]),
        mip.imu_message_format([(0x04, 0)]),
        mip.stream_enable(0x02),
    ):
        (p,) = replies(eng, cmd)
        assert p.ack is not None and p.ack[1] == mip.AckError.INVALID_PARAMETER


def test_format_read_save_load_default(eng: Engine) -> None:
    fmt = [(0x04, 8), (0x05, 8), (0x0C, 8)]
    assert replies(eng, mip.imu_message_format(fmt))[0].ack == (0x08, 0)
    (p,) = replies(eng, mip.imu_message_format(function=mip.Function.READ))
    assert p.values()["format"] == [list(e) for e in fmt]
    replies(eng, mip.imu_message_format(function=mip.Function.SAVE))
    replies(eng, mip.imu_message_format([(0x04, 1)]))
    replies(eng, mip.imu_message_format(function=mip.Function.LOAD))
    assert eng.imu.current.imu_format == tuple(fmt)
    replies(eng, mip.imu_message_format(function=mip.Function.DEFAULT))
    assert eng.imu.current.imu_format == ((0x04, 10), (0x05, 10))


def count_packets(e: Engine, seconds: float) -> dict[int, list[mip.MipPacket]]:
    e.advance_to(e.t + seconds)
    got: dict[int, list[mip.MipPacket]] = {0x80: [], 0x82: []}
    for p in mip.StreamDecoder().feed(e.take_imu()):
        got.setdefault(p.descriptor_set, []).append(p)
    return got


def test_stream_rates_idle_and_resume() -> None:
    e = Engine(EngineConfig(imu_baud=921600))
    replies(e, mip.set_idle())
    replies(e, mip.imu_message_format([(0x04, 8), (0x05, 8), (0x0C, 8)]))  # 125 Hz
    replies(e, mip.filter_message_format([(0x05, 1), (0x0E, 1)]))  # 500 Hz
    replies(e, mip.stream_enable(mip.StreamDevice.IMU))
    replies(e, mip.stream_enable(mip.StreamDevice.FILTER))
    assert count_packets(e, 0.1) == {0x80: [], 0x82: []}  # idle: nothing
    replies(e, mip.resume())
    e.take_imu()
    got = count_packets(e, 1.0)
    # rate = base / decimation: 1000/8 and 500/1 per second of simulated time (the window
    # edges may cut one packet either way)
    assert abs(len(got[0x80]) - 125) <= 1 and abs(len(got[0x82]) - 500) <= 1
    v = got[0x80][0].values()
    assert set(v) == {"scaled_accel_g", "scaled_gyro_rad_s", "euler_rpy_rad"}
    assert got[0x82][0].values()["filter_euler_valid"] == 1
    # upright, z down: -1 g; the default IMU adds white noise of accel_noise_g (2e-3 g) per
    # sample and no bias, so ten sigma (a false alarm about once in 1e23 runs): a sign
    # flip, gravity in m/s^2 or a scale error of 3 % or more fail it
    ten_sigma = 10 * ImuModel().accel_noise_g
    assert v["scaled_accel_g"][2] == pytest.approx(-1.0, abs=ten_sigma), "accel z at rest"
    replies(e, mip.stream_enable(mip.StreamDevice.IMU, False))
    e.take_imu()
    got = count_packets(e, 0.1)
    assert got[0x80] == [] and len(got[0x82]) >= 49


def test_stream_at_startup_and_stop_streaming_fault() -> None:
    e = Engine(EngineConfig(imu_stream_at_startup=True, device_faults=(
        DeviceFault(0.5, "imu_stop_streaming"),
    )))  # fmt: skip
    got = count_packets(e, 0.4)
    # factory formats: 100 Hz each; the packet of the last tick is still on the wire
    assert 39 <= len(got[0x80]) <= 40 and 39 <= len(got[0x82]) <= 40
    count_packets(e, 0.11)
    got = count_packets(e, 0.2)
    assert got[0x80] == [] and got[0x82] == []
    (p,) = replies(e, mip.ping())  # still answers commands
    assert p.ack == (0x01, 0)


def test_baud_change_is_acked_at_the_old_rate() -> None:
    e = Engine(EngineConfig())
    cmd = mip.uart_baud_rate(921600)
    e.feed_imu(cmd, start=0.0)
    e.advance_to(0.05)
    data, times = e.imu_link.take_output(0.05)
    assert mip.decode_packet(data).ack == (0x40, 0)
    # 10 bytes at 115200: 10 bit times each
    assert times[-1] - times[0] == pytest.approx(9 * 10 / 115200, rel=1e-9)
    assert e.imu_link.baud == 921600
    e.feed_imu(mip.ping(), start=e.t)
    e.advance_to(e.t + 0.01)
    data, times = e.imu_link.take_output(e.t)
    assert times[-1] - times[0] == pytest.approx(9 * 10 / 921600, rel=1e-9)
    (p,) = replies(e, mip.uart_baud_rate(function=mip.Function.READ))
    assert p.values()["baud"] == 921600
    (p,) = replies(e, mip.uart_baud_rate(12345))
    assert p.ack == (0x40, mip.AckError.INVALID_PARAMETER)


def test_startup_settings_save_and_load() -> None:
    e = Engine(EngineConfig())
    replies(e, mip.filter_message_format([(0x05, 2)]))
    replies(e, mip.device_startup_settings(mip.Function.SAVE))
    replies(e, mip.filter_message_format([(0x0E, 1)]))
    assert replies(e, mip.device_startup_settings(mip.Function.LOAD))[0].ack == (0x30, 0)
    assert e.imu.current.filter_format == ((0x05, 2),)


def test_muted_imu_answers_nothing() -> None:
    e = Engine(EngineConfig(device_faults=(DeviceFault(0.0, "imu_mute"),)))
    assert replies(e, mip.ping()) == []


def test_filter_lag_and_bias_show_in_the_stream() -> None:
    bias = (0.01, -0.02)
    e = Engine(EngineConfig(imu=ImuModel(angle_bias_rad=bias, euler_noise_rad=0.0)))
    replies(e, mip.filter_message_format([(0x05, 1)]))
    replies(e, mip.stream_enable(mip.StreamDevice.FILTER))
    e.take_imu()
    got = count_packets(e, 0.1)
    roll, pitch, _ = got[0x82][-1].values()["filter_euler_rpy_rad"]
    # upright at rest: the estimate is the bias (float32 on the wire: 1e-6 rad)
    assert (roll, pitch) == (pytest.approx(bias[0], abs=1e-6), pytest.approx(bias[1], abs=1e-6))


@settings(max_examples=examples(60))  # each example runs a fresh engine for 0.2 s of simulated time
@given(st.binary(max_size=400))
def test_random_bytes_never_break_the_imu(garbage: bytes) -> None:
    e = Engine(EngineConfig())
    e.feed_imu(garbage, start=0.0)
    e.advance_to(0.2)
    e.take_imu()
    # a partial packet may be waiting for its length: a valid packet after enough bytes to
    # complete any of them (max 261) still gets its answer
    e.feed_imu(b"\x00" * 262 + mip.ping(), start=e.t)
    e.advance_to(e.t + 0.1)
    acks = [p.ack for p in mip.StreamDecoder().feed(e.take_imu()) if p.descriptor_set == 0x01]
    assert (0x01, 0) in acks


def test_packet_timeout_is_the_mip_sdk_figure() -> None:
    # mip_timeout_from_baudrate: 261 bytes x 10 bits x 1500 / baud, whole milliseconds
    assert packet_timeout_s(115200) == 0.033
    assert packet_timeout_s(921600) == 0.004
    assert packet_timeout_s(9600) == 0.407


def test_a_stale_partial_packet_is_dropped_after_the_packet_timeout() -> None:
    """A header claiming 101 payload bytes, then silence: the next ping is answered (the
    partial packet timed out), not swallowed as the stale packet's payload."""
    e = Engine(EngineConfig())
    e.feed_imu(bytes.fromhex("75 65 01 65"), start=0.0)
    e.advance_to(0.1)  # 0.1 s > 33 ms
    assert replies(e, mip.ping()) and e.imu.stats.packet_timeouts == 1
    # within the timeout the ping's bytes still belong to the partial packet (as in the SDK)
    e2 = Engine(EngineConfig())
    e2.feed_imu(bytes.fromhex("75 65 01 65"), start=0.0)
    e2.advance_to(0.01)
    assert replies(e2, mip.ping()) == []
    assert e2.imu.stats.packet_timeouts == 0


@settings(max_examples=examples(40))
@given(st.binary(max_size=40))
def test_garbage_then_pings_is_answered_after_timeouts(garbage: bytes) -> None:
    """Any garbage, then a ping every 50 ms (> the 33 ms timeout): each timeout drops one
    stale 0x75, so the device answers within one ping more than the garbage holds 0x75s,
    without any filler bytes."""
    e = Engine(EngineConfig())
    e.feed_imu(garbage, start=0.0)
    e.advance_to(0.05)
    e.take_imu()
    for _ in range(garbage.count(0x75) + 1):
        got = replies(e, mip.ping())  # sends at e.t, then 10 ms
        if any(p.ack == (0x01, 0) for p in got):
            return
        e.advance_to(e.t + 0.04)
        e.take_imu()
    raise AssertionError(f"no ACK after {garbage.count(0x75) + 1} pings")


def test_a_flood_is_bounded_on_the_imu_link_too() -> None:
    e = Engine(EngineConfig())
    for _ in range(8):
        e.feed_imu(bytes(65536), end=0.0)
    assert len(e.imu_link.peek_input(10**7)) <= 65536 + RX_LINE_CAPACITY
    assert e.imu_link.rx_overruns > 0

"""The vendors' own clients against the device process on ptys: DynamixelSDK and MSCL.

One device process per module (started by ``SimHwProcess``, stopped with SIGTERM, waited
for with a timeout). Real time: the assertions are about bytes and values, never speed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import dynamixel_sdk as sdk
import mscl
import pytest
from dynamixel_sdk import port_handler

from omburo.sim_hw.runtime.client import SimHwProcess

COMM_SUCCESS = sdk.COMM_SUCCESS


@pytest.fixture(scope="module")
def simhw() -> Iterator[SimHwProcess]:
    # P,R: pitch -2, roll 1 degree (docs/model.md's order); MIP reports roll, pitch, yaw
    with SimHwProcess(["--seed", "5", "--imu-bias-deg=-2.0,1.0"]) as p:
        yield p
    assert p.proc.returncode == 0, p.stderr()  # clean shutdown on SIGTERM


@pytest.fixture(scope="module")
def port(simhw: SimHwProcess) -> Iterator[sdk.PortHandler]:
    # The SDK waits 2 x LATENCY_TIMER + 2 ms (34 ms: a USB adapter's latency timer) for a
    # status. On a shared two-core machine under `pytest -n 2` the device process was once
    # seen to answer later than that (a PING timed out); these tests are about bytes and
    # values, not speed (bench_sim_hw.py measures that), so the wait is 0.4 s here.
    saved = port_handler.LATENCY_TIMER
    port_handler.LATENCY_TIMER = 200
    ph = sdk.PortHandler(simhw.info["dynamixel"])
    assert ph.openPort() and ph.setBaudRate(1_000_000)
    yield ph
    ph.closePort()
    port_handler.LATENCY_TIMER = saved


def test_sdk_ping_and_reads(port: sdk.PortHandler) -> None:
    pk = sdk.PacketHandler(1.0)
    for sid in (1, 2):
        model, res, err = pk.ping(port, sid)  # PING, then READ(0, 2)
        assert (model, res, err) == (310, COMM_SUCCESS, 0)
    assert pk.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT
    assert pk.read1ByteTxRx(port, 1, 3) == (1, COMM_SUCCESS, 0)  # ID
    assert pk.read2ByteTxRx(port, 2, 0) == (310, COMM_SUCCESS, 0)
    value, res, err = pk.read4ByteTxRx(port, 1, 36)  # Present Position and Speed at once
    assert res == COMM_SUCCESS and err == 0
    assert value & 0xFFFF == 2048 and value >> 16 == 0  # beta = 0 at rest


def test_sdk_writes_and_range_error(port: sdk.PortHandler) -> None:
    pk = sdk.PacketHandler(1.0)
    assert pk.write1ByteTxRx(port, 1, 25, 1) == (COMM_SUCCESS, 0)  # LED
    assert pk.read1ByteTxRx(port, 1, 25)[0] == 1
    # a goal write turns the torque on (sim_hw/devices/mx64_bus.py, write rule (a)): Torque
    # Limit 0 first keeps the roller still, so that the robot is at rest for MSCL below
    assert pk.write2ByteTxRx(port, 2, 34, 0) == (COMM_SUCCESS, 0)
    assert pk.write2ByteTxRx(port, 2, 30, 1000) == (COMM_SUCCESS, 0)
    assert pk.read2ByteTxRx(port, 2, 30)[0] == 1000
    assert pk.read1ByteTxRx(port, 2, 24)[0] == 1
    assert pk.write4ByteTxRx(port, 2, 30, 2048 | (100 << 16)) == (COMM_SUCCESS, 0)
    assert pk.read2ByteTxRx(port, 2, 32)[0] == 100
    assert pk.write1ByteTxRx(port, 2, 24, 0) == (COMM_SUCCESS, 0)  # off again
    res, err = pk.write2ByteTxRx(port, 1, 30, 5000)  # Goal Position 0..4095
    assert res == COMM_SUCCESS and err & 0x08


def test_sdk_sync_write_and_bulk_read(port: sdk.PortHandler) -> None:
    pk = sdk.PacketHandler(1.0)
    group = sdk.GroupSyncWrite(port, pk, 34, 2)  # Torque Limit
    assert group.addParam(1, bytes([100, 0])) and group.addParam(2, bytes([200, 1]))
    assert group.txPacket() == COMM_SUCCESS
    param = [2, 1, 34, 2, 2, 34]  # [length, id, address] each; the SDK adds the 0x00
    assert pk.bulkReadTx(port, param, len(param)) == COMM_SUCCESS
    first, res1 = pk.rxPacket(port)
    second, res2 = pk.rxPacket(port)
    assert res1 == COMM_SUCCESS and res2 == COMM_SUCCESS
    # status = FF FF ID LEN ERR P1 P2 CHK: servo 1 first (list order), then servo 2
    assert (first[2], first[5] | first[6] << 8) == (1, 100)
    assert (second[2], second[5] | second[6] << 8) == (2, 456)


def test_mscl_configures_and_streams(simhw: SimHwProcess) -> None:
    conn = mscl.Connection.Serial(simhw.info["imu"], 115200)
    try:
        node = mscl.InertialNode(conn)
        assert node.ping()
        node.setToIdle()
        assert node.modelName().strip() == "3DM-GX4-25"
        assert node.getDataRateBase(mscl.MipTypes.CLASS_AHRS_IMU) == 1000
        channels = mscl.MipChannels()
        for field in (
            mscl.MipTypes.CH_FIELD_SENSOR_SCALED_ACCEL_VEC,
            mscl.MipTypes.CH_FIELD_SENSOR_SCALED_GYRO_VEC,
            mscl.MipTypes.CH_FIELD_SENSOR_EULER_ANGLES,
        ):
            channels.append(mscl.MipChannel(field, mscl.SampleRate.Hertz(100)))
        node.setActiveChannelFields(mscl.MipTypes.CLASS_AHRS_IMU, channels)
        node.enableDataStream(mscl.MipTypes.CLASS_AHRS_IMU)
        node.resume()
        deadline = time.monotonic() + 10.0
        values: dict[str, float] = {}
        while time.monotonic() < deadline and len(values) < 9:
            for packet in node.getDataPackets(200):
                for point in packet.data():
                    values[point.channelName()] = point.as_float()
        assert len(values) == 9, values
        # upright at rest: +1 g on z (IMU axes = body axes, sim_hw/devices/sensors.py); the noise is
        # 2e-3 g per sample, so 0.02 g is ten sigma
        assert values["scaledAccelZ"] == pytest.approx(-1.0, abs=0.02)  # z down, at rest
        # the attitude is the bias given on the command line (noise 5e-5 rad)
        assert values["roll"] == pytest.approx(math.radians(1.0), abs=1e-3)
        assert values["pitch"] == pytest.approx(math.radians(-2.0), abs=1e-3)
        node.setToIdle()
    finally:
        conn.disconnect()


def test_a_device_process_that_does_not_announce_its_ports_in_time_is_one_line() -> None:
    """A loaded machine can delay sim-hw's ports line past the wait: the error says so in
    one line (host/cli prints it as it is, no traceback)."""
    from omburo.sim_hw.runtime.client import SimHwProcess, SimHwStartError

    with pytest.raises(
        SimHwStartError, match=r"^sim-hw did not start: no ports line within 0.01 s$"
    ):
        SimHwProcess([], timeout=0.01)

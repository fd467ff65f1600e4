"""Byte faults on the links: seeded, per direction, and the devices survive them."""

from __future__ import annotations

import itertools
import subprocess
import sys

import pytest

from omburo.protocol import dynamixel as dxl
from omburo.sim_hw.devices.engine import DeviceFault, Engine, EngineConfig
from omburo.sim_hw.devices.wire import ByteFaults
from omburo.sim_hw.runtime.cli import main


def poll(e: Engine, n: int) -> tuple[bytes, int]:
    """n READs of servo 1's position, 2 ms apart; all bytes back and the good statuses."""
    out = bytearray()
    for _ in range(n):
        e.feed_dxl(dxl.read(1, 36, 2), start=e.t)
        e.advance_to(e.t + 0.002)
        out += e.take_dxl()
    good = dxl.StreamDecoder("status", gap_s=None).feed(bytes(out))
    return bytes(out), len(good)


def test_tx_corruption_is_seeded_and_counted() -> None:
    cfg = {"dxl_tx_faults": ByteFaults(corrupt=0.05)}
    a, good_a = poll(Engine(EngineConfig(seed=1, **cfg)), 200)
    b, _ = poll(Engine(EngineConfig(seed=1, **cfg)), 200)
    c, _ = poll(Engine(EngineConfig(seed=2, **cfg)), 200)
    assert a == b and a != c
    # 8-byte statuses, 5 % of bytes hit: P(clean) = 0.95^8 = 0.66; 200 polls give 133 on
    # average with a binomial sd of 6.7: 100..165 is about five sd either side
    assert 100 <= good_a <= 165


def test_rx_drop_and_insert_leave_the_servo_answering() -> None:
    e = Engine(EngineConfig(seed=4, dxl_rx_faults=ByteFaults(drop=0.02, insert=0.02)))
    _, good = poll(e, 200)
    # a request of 8 bytes survives with P = (0.98 * 0.98)^8 = 0.72; the damaged ones get
    # a checksum error status, none, or (rarely) an answer to a mangled address
    assert good >= 100
    assert e.dxl_link.rx_faults.counts["drop"] > 0 and e.dxl_link.rx_faults.counts["insert"] > 0


def test_delay_spreads_the_bytes() -> None:
    e = Engine(EngineConfig(dxl_tx_faults=ByteFaults(delay=1.0, delay_s=0.001)))
    e.feed_dxl(dxl.ping(1), start=0.0)
    e.advance_to(0.05)
    _, times = e.dxl_link.take_output(0.05)
    assert len(times) == 6
    # every byte gets a 1 ms gap before it on top of its 10 us wire time
    assert [round(b - a, 9) for a, b in itertools.pairwise(times)] == [0.00101] * 5


def test_fault_specs_parse_and_refuse() -> None:
    assert ByteFaults.parse("corrupt=0.1,delay_s=0.003") == ByteFaults(corrupt=0.1, delay_s=0.003)
    with pytest.raises(ValueError):
        ByteFaults.parse("corupt=0.1")
    with pytest.raises(ValueError):
        ByteFaults(drop=2.0)
    assert DeviceFault.parse("servo_overload:2@1.5") == DeviceFault(1.5, "servo_overload", 2)
    with pytest.raises(ValueError):
        DeviceFault.parse("servo_overload@1")  # needs an ID


MAIN = "import sys; from omburo.host.cli import main; sys.exit(main(sys.argv[1:]))"


def test_command_line_refuses_bad_options() -> None:
    for bad in (["--dxl-baud", "123"], ["--fault", "nonsense@1"], ["--ids", "1"]):
        r = subprocess.run(
            [sys.executable, "-c", MAIN, "sim-hw", *bad],
            capture_output=True,
            timeout=60,
        )
        assert r.returncode == 2, (bad, r.stderr)


# Bad values refused by name: (argv, the option the one line must name)
BAD_OPTIONS = [
    (["--theta0-deg", "nan,0"], "--theta0-deg"),
    (["--theta0-deg", "0,inf"], "--theta0-deg"),
    (["--imu-bias-deg", "inf,0"], "--imu-bias-deg"),
    (["--gyro-bias-dps", "0", "nan", "0"], "--gyro-bias-dps"),
    (["--imu-noise", "-1"], "--imu-noise"),
    (["--filter-lag-ms", "nan"], "--filter-lag-ms"),
    (["--incline-deg", "inf"], "--incline-deg"),
    (["--incline-azimuth-deg", "nan"], "--incline-azimuth-deg"),
    (["--push", "1,0.1,nan,0,0"], "--push"),
    (["--push", "1,0.1,1e400,0,0"], "--push"),
    (["--fault", "servo_mute:7@1"], "--fault"),  # --ids are 1,2
    (["--fault", "imu_mute@nan"], "--fault"),
    (["--imu-baud", "7"], "--imu-baud"),
    (["--dxl-baud", "123"], "--dxl-baud"),
    (["--seed", "-1"], "--seed"),
    (["--return-delay", "255"], "--return-delay"),
    (["--ids", "1,300"], "--ids"),
    (["--ids", "3,3"], "--ids"),
    (["--dxl-rx-faults", "drop=nan"], "--dxl-rx-faults"),
    (["--control", "x.sock"], "--control"),  # without --lockstep (issue 16)
]


@pytest.mark.parametrize(("argv", "option"), BAD_OPTIONS)
def test_bad_values_are_refused_by_name_in_one_line(argv, option, capsys) -> None:
    # main() refuses before it opens anything, so it runs in this process
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's refusal
        status = exc.code
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and option in lines[0] and "Traceback" not in err, err

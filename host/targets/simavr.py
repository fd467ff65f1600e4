"""The paper's experiments with the real ATmega2560 binary in simavr (``--target simavr``).

The ELF that ``make firmware`` builds (build/avr/omburo.elf: firmware/core, protocol, app and
board/avr, never board/host) runs in libsimavr (sim_hw/avr/chip.py). Its USART1 (the RS-485
bus) and USART2 (the IMU) are bridged to the same simulated MX-64 servos and 3DM-GX4-25 that
``omburo sim-hw`` runs (sim_hw.devices.Engine, in this process), with every byte stamped by
the simulated chip's clock: the chip's cycle counter is the one clock of the run, so it is
deterministic. USART0 (telemetry) is read back and decoded; velocity commands go in there.

Co-simulation (sim_hw/avr/bridge.py): the chip runs in C until the devices could act (the
IMU's next packet, a fault, a bus packet's end arriving) or until it writes the last byte of a
bus packet; there the bytes it sent go to the devices with their cycle stamps, and the
devices' output is queued on the chip's USART at its exact cycle, before its first byte.
"""

from __future__ import annotations

import itertools
import math
import subprocess
import time
from pathlib import Path

import numpy as np

from omburo.host.firmware.facts import CONTROL_PERIOD_S
from omburo.host.firmware.faults import FirmwareFault
from omburo.host.firmware.telemetry import TelemetryStream, velocity_command
from omburo.host.targets.result import FirmwareRecord, Run, commanded_motor_torque
from omburo.host.targets.robot import UnsupportedScenarioError, engine_config, robot_for
from omburo.host.targets.scenario import Scenario
from omburo.protocol.dynamixel import BROADCAST_ID, HEADER, Instruction
from omburo.protocol.mx64 import BY_KEY
from omburo.sim_hw.avr.bridge import AvrDeviceBridge
from omburo.sim_hw.avr.chip import F_CPU, AvrError, Mega2560
from omburo.sim_hw.avr.vcd import watch_trace_pins, write_vcd
from omburo.sim_hw.devices.engine import Engine
from omburo.sim_hw.devices.sensors import true_euler
from omburo.sim_hw.plant.params import PAPER, PlantParams
from omburo.sim_hw.robot_file import DEFAULT_ROBOT, load_robot, power_on
from omburo.sim_hw.robot_file import Robot as RobotFile

ROOT = Path(__file__).resolve().parents[2]
ELF = ROOT / "build" / "avr" / "omburo.elf"
PERIOD_S = CONTROL_PERIOD_S  # host/firmware/facts.py


def build_elf(robot: Path | None = None, dxl_timeout_us: int | None = None) -> Path:
    """``make firmware [ROBOT=FILE] [DXL_TIMEOUT_US=N]`` (the same rule users run; a no-op
    when up to date); returns the ELF, where mk/firmware.mk puts it."""
    args, folder = [], "avr"
    if robot is not None and Path(robot).resolve() != DEFAULT_ROBOT.resolve():
        args.append(f"ROBOT={Path(robot).resolve()}")
        folder += f"-{Path(robot).stem}"
    if dxl_timeout_us is not None:
        args.append(f"DXL_TIMEOUT_US={dxl_timeout_us}")
        folder += f"-dxl{dxl_timeout_us}"
    subprocess.run(["make", "--no-print-directory", "-s", "firmware", *args], cwd=ROOT,
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    return ROOT / "build" / folder / "omburo.elf"


# the torque command: SYNC WRITE (Protocol 1.0) to all servos of the goal words, from Goal
# Torque (addr 71) in torque mode or Moving Speed (addr 32) in wheel mode (motor.mode; the
# paper's controller runs in wheel mode too): either, so that the image's own mode decides
_TORQUE_COMMAND = HEADER + bytes([BROADCAST_ID])
_GOAL_ADDRESSES = (BY_KEY["goal_torque"].address, BY_KEY["moving_speed"].address)


def _torque_commands(sent: list[tuple[int, int]]) -> list[float]:
    """When the chip wrote the first byte of each goal-word sync write: FF FF FE, LEN,
    0x83, 71 or 32 in the bus bytes it sent (cycle of each byte's UDR write)."""
    data = bytes(b for _, b in sent)
    out = []
    i = data.find(_TORQUE_COMMAND)
    while 0 <= i < len(data) - 5:
        if data[i + 4] == Instruction.SYNC_WRITE and data[i + 5] in _GOAL_ADDRESSES:
            out.append(sent[i][0] / F_CPU)
        i = data.find(_TORQUE_COMMAND, i + 1)
    return out


_TORQUE_ENABLE = BY_KEY["torque_enable"].address


def _torque_off(sent: list[tuple[int, int]], commands: list[float]) -> float | None:
    """When the chip wrote the first byte of its first torque-off (a SYNC WRITE of 0 to
    Torque Enable, addr 24, for every servo) after the first torque command (the boot's
    set-up writes come before it), as the host target's torque_off_s."""
    if not commands:
        return None
    after = commands[0]
    data = bytes(b for _, b in sent)
    i = data.find(_TORQUE_COMMAND)
    while 0 <= i < len(data) - 6:
        length = data[i + 3]
        if (
            data[i + 4] == Instruction.SYNC_WRITE
            and data[i + 5] == _TORQUE_ENABLE
            and sent[i][0] / F_CPU > after
            and data[i + 6] == 1
            and not any(data[i + 8 : i + 3 + length : 2])
        ):
            return sent[i][0] / F_CPU
        i = data.find(_TORQUE_COMMAND, i + 1)
    return None


def _latencies(imu_times: list[float], commands: list[float], byte_s: float) -> list[float]:
    """From the last byte of each IMU packet reaching the chip (a byte followed by a gap of
    more than 1.5 bytes) to the first byte of the torque command that answers it (the step
    runs on the IMU packet): the first one before the next IMU byte arrives. A packet that
    starts no step (during boot, after a fault) has none and is left out.

    The arrival is taken on the chip's side: one simavr byte time after the harness handed
    the byte to simavr's receiver (its stop bit is in then: tests/sim_hw/test_avr_board.py), not the
    device's wire time. The feed spaces bytes by simavr's 11-bit byte time, so over a 38-byte
    packet the chip gets the last byte ~4,000 cycles after the wire's (10-bit) end, a lag of
    the simulator that is no part of the firmware's latency.

    A packet whose last byte arrived before the run's first torque command is left out, as
    `_bus_times` leaves out the first period: it reached the chip while the firmware was
    still booting (its servo set-up on the bus), and the first step after arming answers it
    when the boot ends, not when it arrived (measured: a packet that ended 50 us before the
    boot's last read was sent, answered 0.70 ms after it; every later packet ~0.42 ms)."""
    out: list[float] = []
    if not imu_times:  # no IMU byte reached the chip (an IMU link that drops every byte)
        return out
    starts = np.array(commands)
    booted = starts[0] if len(starts) else np.inf  # the first torque command
    times = np.array(imu_times)
    nxt = np.append(times[1:], np.inf)
    for e, following in zip(times, nxt, strict=True):
        if following - e <= 1.5 * byte_s:
            continue  # not the last byte of a packet
        if e < booted:
            continue  # a packet of the boot
        later = starts[(starts > e) & (starts < following)]
        if len(later):
            out.append(float(later[0] - e))
    return out


def _bus_times(commands: list[float], replies: list[float]) -> list[float]:
    """Bus time of each control period: from the first byte of its torque command to the
    last reply byte that reached the chip before the next command (the sync write, the bulk
    read and both statuses, with the servos' return delay and simavr's 11-bit bytes). The
    first period is left out: the end of the boot's servo set-up shares it."""
    out = []
    arrived = np.array(replies)
    for start, stop in itertools.pairwise([*commands[1:], np.inf]):
        within = arrived[(arrived > start) & (arrived < stop)]
        if len(within):
            out.append(float(within[-1] - start))
    return out


def run_simavr(
    sc: Scenario,
    seed: int = 0,
    elf: Path | None = None,
    params: PlantParams = PAPER,
    robot_file: RobotFile | None = None,
    gdb_port: int | None = None,
    vcd: Path | None = None,
    vcd_pins: tuple[str, ...] = (),
    fast_forward: bool = True,
) -> Run:
    """Run one scenario with the AVR ELF in simavr; deterministic for a seed.

    The body of ``SimavrTarget`` (host/targets/__init__.py), whose ``run`` checks the
    scenario once, before it calls this: called directly, the fields it refuses
    (``SimavrTarget.refuses``) are not refused, nor honoured.

    Parameters
    ----------
    sc : Scenario
        What to run; its simulated robot is ``robot_for(sc, seed, params)``, the devices'
        ``EngineConfig`` from ``engine_config`` (device and byte faults included).
    seed : int
        Seed of the devices' random choices.
    elf : Path, optional
        The firmware; default: ``make firmware``'s build/avr/omburo.elf, built first.
    params : PlantParams
        Plant parameters of the simulated robot.
    robot_file : sim_hw.robot_file.Robot, optional
        How the board is wired and how the devices come up (default: robots/omburo.toml,
        this project's board). Any ATmega2560 image runs with its own: the metrics come
        from the plant's true state, so a firmware without this project's telemetry gets
        the same metrics and figures.
    gdb_port : int, optional
        Start simavr's gdb stub on this TCP port and hold the chip at reset until avr-gdb
        connects and continues (docs/debugging.md); simulated time stops while it holds it.
    vcd : Path, optional
        Write a value-change dump of the chip's pins and USART bytes here at the end
        (sim_hw/avr/vcd.py): the direction pin of the robot file and ``vcd_pins`` (e.g. "PH5").
    fast_forward : bool
        Jump over the passes of a busy-wait whose state repeats (``Mega2560``): the same
        run to the cycle, faster; off runs every instruction.

    Returns
    -------
    Run
        One row per control period; ``extra`` holds the chip's figures (latency, bus
        time, stack high-water mark, speed) and what the chip sent on its other USARTs
        (``serial_output``, e.g. an Arduino sketch's ``Serial.print``).

    Raises
    ------
    UnsupportedScenarioError
        A velocity reference on a board whose robot file wires no telemetry USART (the
        fields ``SimavrTarget.refuses`` are refused by ``SimavrTarget.run``, before this).
    """
    board = robot_file or load_robot(DEFAULT_ROBOT)
    roles = board.roles()
    UART_DXL, UART_IMU = roles["dynamixel"], roles["imu"]
    UART_TELEMETRY = roles.get("telemetry")
    if sc.velocity is not None and UART_TELEMETRY is None:
        raise UnsupportedScenarioError(
            "simavr",
            "velocity",
            "the robot file wires no telemetry_usart: nothing on this "
            "board takes a velocity reference",
        )
    robot = robot_for(sc, seed, params)
    elf = elf or build_elf()
    target = Mega2560(elf, fast_forward=fast_forward)
    traced = watch_trace_pins(target, board, vcd_pins) if vcd is not None else {}
    if gdb_port is not None:
        try:
            target.gdb(gdb_port)
        except AvrError as exc:
            raise ValueError(f"--gdb {gdb_port}: {exc}") from None
    eng = Engine(power_on(board, engine_config(robot)))
    telemetry = TelemetryStream()
    sent = {UART_TELEMETRY: 0} if UART_TELEMETRY is not None else {}
    end = sc.duration_s
    next_log = PERIOD_S
    v_cmd = (0.0, 0.0)
    next_command = 0.0  # the velocity reference goes out once per period, as a host sends it
    rows_t, rows_s, rows_imu, rows_v, rows_att, rows_xy = [], [], [], [], [], []
    rows_u, rows_tau = [], []  # the firmware's u (its telemetry), the servos' torques
    lifted = False  # the contact's reports at the logged instants, as the host target's
    slip_periods = 0
    frames = []
    telemetry_bytes = bytearray()  # kept for the log (host/experiments/logs.py run_rows)
    pin = board.board.servo_direction_pin  # the bus transceiver's DE and /RE
    bridge = AvrDeviceBridge(  # the chip meets the devices
        target, eng, UART_DXL, UART_IMU, direction_pin=(pin.port, pin.bit)
    )
    wall_start = time.perf_counter()
    t = 0.0
    while t < end:
        # the velocity reference goes out once per period, as a host sends it
        if sc.velocity is not None and t >= next_command:
            next_command += PERIOD_S
            v = sc.velocity(t)
            if v != v_cmd:
                target.uart_send(UART_TELEMETRY, velocity_command(*v))
                v_cmd = v
        t_next = min(end, next_log)
        bridge.run_to(t_next)  # chip and devices, met at their events (sim_hw/avr/bridge.py)
        if UART_TELEMETRY is not None:
            tel = target.uart_received(UART_TELEMETRY, sent[UART_TELEMETRY])
            sent[UART_TELEMETRY] += len(tel)
            chunk = bytes(b for _, b in tel)
            telemetry_bytes += chunk
            frames += telemetry.feed(chunk)
        t = t_next
        if t >= next_log - 1e-12:
            next_log += PERIOD_S
            state = [float(v) for v in eng.state]
            roll, pitch, _ = true_euler(eng.state, sc.incline)
            last = frames[-1] if frames else None
            # what the firmware saw, from its telemetry; unknown without (a foreign one)
            seen = last.theta_rad if last is not None else (math.nan, math.nan)
            rows_t.append(t)
            rows_s.append(state)
            rows_imu.append(seen)
            rows_u.append(last.u_Nm if last is not None else (math.nan, math.nan))
            rows_tau.append((float(eng.tau[0]), float(eng.tau[1])))
            rows_v.append(v_cmd)
            rows_att.append((pitch, roll))
            rows_xy.append(eng.plant.wheel_xy(state))  # with the slid distance, if any
            if (c := eng.contact) is not None:
                lifted |= bool(c.lifted_off)
                slip_periods += bool(c.slipped)
            if eng.fallen:
                break
    state = np.array(rows_s)
    wall_s = time.perf_counter() - wall_start
    imu_byte = target.uart_cycles_per_byte(UART_IMU)
    dxl_byte = target.uart_cycles_per_byte(UART_DXL)
    commands = _torque_commands(target.uart_received(UART_DXL))
    xy = np.array(rows_xy, dtype=float).reshape(-1, 2)  # x = R psi1, y = r psi2, plus slip
    # what the firmware commanded of each motor where it says (its u through the gear); a
    # firmware without this project's telemetry (a foreign one: the paper's drives Moving
    # Speed in wheel mode) is judged by the torques its servos applied
    # (and so is a wheel-mode build of this firmware, whose u are speeds)
    torque = None
    if frames:
        torque = commanded_motor_torque(
            robot.params, np.array(rows_u, dtype=float).reshape(-1, 2).T
        )
    if torque is None:
        torque = np.array(rows_tau, dtype=float).reshape(-1, 2)
    if vcd is not None:
        write_vcd(vcd, target, traced, {u: role for role, u in roles.items()})
    last = frames[-1] if frames else None
    return Run(
        scenario=sc,
        t=np.array(rows_t),
        state=state,
        xy=xy,
        v_cmd=np.array(rows_v, dtype=float),
        imu_pitch_roll=np.array(rows_imu, dtype=float),
        attitude=np.array(rows_att, dtype=float),
        lifted_off=lifted,
        slip_time_s=slip_periods * PERIOD_S,
        motor_torque=torque,
        faults={FirmwareFault.of(f.app_fault, f.core_fault) for f in frames if f.app_fault},
        firmware=FirmwareRecord(
            state=last.state_name if last else "no telemetry",
            fault=FirmwareFault.of(last.app_fault, last.core_fault)
            if last and last.app_fault
            else None,
            fault_id=last.fault_id if last else 0,
            fault_info=last.fault_info if last else 0,
            counters=dict(last.counters) if last else {},
            # as the host target's: the first torque off after the first torque command
            torque_off_s=_torque_off(target.uart_received(UART_DXL), commands),
            telemetry_frames=len(frames),
        ),
        extra={
            "log": {"telemetry": bytes(telemetry_bytes)},  # decoded when a log is written
            "usart_bytes_in": {r: len(target.uart_delivered(u)) for r, u in roles.items()},
            "telemetry_errors": dict(telemetry.errors),
            "imu_to_torque_latency_s": _latencies(
                [(c + imu_byte) / F_CPU for c, _ in target.uart_delivered(UART_IMU)],
                commands,
                imu_byte / F_CPU,
            ),
            "bus_time_per_period_s": _bus_times(
                commands, [(c + dxl_byte) / F_CPU for c, _ in target.uart_delivered(UART_DXL)]
            ),
            # a HEX has no symbols: no __heap_start to paint the stack from
            "stack_high_water_bytes": target.stack_high_water()
            if target.image_kind == "elf"
            else None,
            "serial_output": {
                f"usart{u}": target.uart_bytes(u).decode("latin-1")
                for u in range(4)
                if u not in roles.values() and target.uart_bytes(u)
            },
            "simulated_s_per_wall_s": (rows_t[-1] if rows_t else 0.0) / max(wall_s, 1e-9),
            # the share of the run the CPU slept (hal_idle), cycles simavr skipped at once
            "chip_asleep_fraction": target.slept_cycles / max(target.cycle, 1),
            # the share of the cycles in busy-wait passes jumped over (Mega2560 fast_forward)
            "chip_fast_forward_fraction": target.skipped_cycles / max(target.cycle, 1),
        },
    )

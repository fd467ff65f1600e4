"""The command line of the device process: ``omburo sim-hw`` and
``python -m omburo.sim_hw.runtime.cli``.

The options (``add_arguments``), their mapping to the simulated robot
(``config_from_args``), ``serve`` (the process on its ports with either clock) and
``main``; the engine and its ports are sim_hw/runtime/device_process.py's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn, TextIO

from ..devices.engine import DeviceFault, EngineConfig, Push, baud_register
from ..devices.gx4 import BAUD_RATES as GX4_BAUD_RATES
from ..devices.sensors import ImuModel
from ..devices.wire import ByteFaults
from ..plant.dynamics import Incline
from ..plant.params import PAPER
from ..profile import Profile, apply_profile
from ..robot_file import SERVO_ID_MAX, Robot, power_on
from . import device_process
from .device_process import RESET_SIGNAL, DeviceProcess
from .lockstep import LockstepServer, check_control_path
from .realtime_loop import run_realtime
from .transport import TtyEnd


class StopRequestedError(Exception):
    """SIGINT or SIGTERM came while a request was being answered: the process ends."""


class _Parser(argparse.ArgumentParser):
    """Bad input: one line naming the option, exit status 2 (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"sim-hw: {message}\n")


def _finite(low: float = -math.inf, high: float = math.inf) -> Callable[[str], float]:
    """An option's type: a finite number in [low, high]."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"a finite number, got {text!r}")
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"a number in [{low}, {high}], got {text!r}")
        return v

    return parse


def _integer(low: int, high: int | None = None) -> Callable[[str], int]:
    """An option's type: an integer in [low, high]."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if v < low or (high is not None and v > high):
            what = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"
            raise argparse.ArgumentTypeError(f"{what}, got {v}")
        return v

    return parse


def _pair(text: str, name: str) -> tuple[float, float]:
    parts = [p for p in text.split(",") if p.strip()]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {name} numbers") from None
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"expected two numbers {name}, got {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"finite numbers {name}, got {text!r}")
    return values[0], values[1]


def _theta0(text: str) -> tuple[float, float]:
    """A release attitude: beyond the engine's fall angle the body starts on the ground."""
    t1, t2 = _pair(text, "T1,T2")
    limit = math.degrees(EngineConfig.fall_angle_rad)
    if max(abs(t1), abs(t2)) >= limit:
        raise argparse.ArgumentTypeError(f"pitch and roll within +-{limit:g} deg, got {text!r}")
    return t1, t2


def _faults(text: str) -> ByteFaults:
    try:
        return ByteFaults.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def hold_seconds(text: str) -> float:
    """``--hold-s``'s type: a time >= 0 (s) until which the body is held (EngineConfig)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f"a time >= 0 (s), got {text!r}")
    return v


HOLD_HELP = (
    "a held start: the body is held at its initial attitude, the wheel free to turn (as a "
    "hand or a stand holds it while the firmware boots), until T s, then released; the "
    "metrics start at the release (default 0: released at once)"
)


def _push(text: str) -> Push:
    try:
        return Push.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _device_fault(text: str) -> DeviceFault:
    try:
        return DeviceFault.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _ids(text: str) -> tuple[int, int]:
    try:
        ids = tuple(int(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not two integers") from None
    if len(ids) != 2 or ids[0] == ids[1]:
        raise argparse.ArgumentTypeError(f"two different IDs (wheel, roller), got {text!r}")
    if not all(0 <= i <= SERVO_ID_MAX for i in ids):
        raise argparse.ArgumentTypeError(f"IDs are 0..{SERVO_ID_MAX}, got {text!r}")
    return ids[0], ids[1]


def _dxl_baud(text: str) -> int:
    v = _integer(1)(text)
    try:
        baud_register(v)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{v}: not a rate the MX-64 offers (2,000,000/(v+1))"
        ) from None
    return v


def _imu_baud(text: str) -> int:
    v = _integer(1)(text)
    if v not in GX4_BAUD_RATES:
        rates = ", ".join(map(str, GX4_BAUD_RATES))
        raise argparse.ArgumentTypeError(f"one of the GX4-25's rates ({rates}), got {v}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of the device process (shared by ``omburo sim-hw``)."""
    p.add_argument("--dxl-baud", type=_dxl_baud, default=1_000_000, help="servo bus bit rate")
    p.add_argument("--imu-baud", type=_imu_baud, default=115200, help="IMU link bit rate")
    p.add_argument("--seed", type=_integer(0), default=0, help="seed of every random choice")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a plant parameter other than Table II's (SI units, names of sim_hw/plant/params.py), "
        "repeatable: a Monte Carlo draw, a heavier body",
    )
    p.add_argument(
        "--profile",
        default="ideal",
        help="the robot's imperfections: ideal, realistic or a TOML profile file (docs/model.md)",
    )
    p.add_argument("--ids", type=_ids, default=(1, 2), help="wheel,roller servo IDs")
    p.add_argument(
        "--return-delay",
        type=_integer(0, 254),  # Return Delay Time (5): 0..254
        default=None,
        metavar="V",
        help="Return Delay Time (5) at power-on, x 2 us (default: 250)",
    )
    p.add_argument(
        "--imu-bias-deg",
        type=lambda s: _pair(s, "P,R"),
        default=(0.0, 0.0),
        metavar="P,R",
        help="attitude bias, pitch,roll (deg; theta1, theta2 as docs/model.md orders them)",
    )
    p.add_argument(
        "--gyro-bias-dps",
        type=_finite(),
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("X", "Y", "Z"),
        help="gyro bias (deg/s)",
    )
    p.add_argument(
        "--imu-noise",
        type=_finite(0.0),
        default=1.0,
        help="scale of the default IMU noise (0: none)",
    )
    p.add_argument(
        "--filter-lag-ms",
        type=_finite(0.0),
        default=5.0,
        help="first-order lag of the filter outputs (0x82)",
    )
    p.add_argument(
        "--imu-stream-at-startup",
        action="store_true",
        help="the IMU's startup settings stream (default: idle until enabled)",
    )
    p.add_argument(
        "--incline-deg",
        type=_finite(-89.0, 89.0),
        default=0.0,
        help="ground slope gamma (deg)",
    )
    p.add_argument(
        "--incline-azimuth-deg",
        type=_finite(),
        default=0.0,
        help="direction the slope falls towards, from the X axis (deg)",
    )
    p.add_argument(
        "--theta0-deg",
        type=_theta0,
        default=(0.0, 0.0),
        metavar="T1,T2",
        help="initial body pitch,roll from the ground normal",
    )
    for link in ("dxl", "imu"):
        for direction, what in (("rx", "host to device"), ("tx", "device to host")):
            p.add_argument(
                f"--{link}-{direction}-faults",
                type=_faults,
                default=ByteFaults(),
                metavar="SPEC",
                help=f"{link} byte faults, {what}: corrupt=R,drop=R,insert=R,delay=R,delay_s=S",
            )
    p.add_argument(
        "--fault",
        type=_device_fault,
        action="append",
        default=[],
        metavar="KIND[:ID]@T",
        help="device fault at simulated time T, e.g. "
        "servo_overload:1@2, servo_mute:2@0, imu_stop_streaming@1 (repeatable)",
    )
    p.add_argument("--hold-s", type=hold_seconds, default=0.0, metavar="T", help=HOLD_HELP)
    p.add_argument(
        "--push",
        type=_push,
        action="append",
        default=[],
        metavar="T,DURATION,FX,FY,FZ",
        help="a force on the body's centre of mass (N, ground frame) from T for DURATION s "
        "(repeatable), e.g. 8,0.1,6,0,0",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="time moves only on the control socket's advance commands",
    )
    p.add_argument("--control", default=None, help="control socket path (lockstep)")
    p.add_argument(
        "--dxl-port",
        default=None,
        metavar="PATH",
        help="the servo bus on this existing serial device (e.g. /dev/ttyUSB0) instead of a "
        "new pty; real time only (docs/hil.md)",
    )
    p.add_argument(
        "--imu-port",
        default=None,
        metavar="PATH",
        help="the IMU on this existing serial device instead of a new pty; real time only",
    )
    p.add_argument(
        "--robot",
        default=None,
        metavar="FILE",
        help="a robot file (docs/robot-file.md): the servos and the IMU come up as it says "
        "(IDs, baud, return delay, wheel mode, directions; IMU baud, format, streaming, mounting)",
    )
    p.add_argument(
        "--state-log",
        default=None,
        metavar="FILE",
        help="write the robot's true state to FILE (float64 records, "
        "sim_hw/runtime/device_process.py STATE_LOG_FIELDS: times, state, fallen, wheel "
        "position; real time only)",
    )
    p.add_argument("--trace", action="store_true",
                   help="print the host's bytes (and the servos' replies) on stderr")  # fmt: skip


def _exact(value: float, forward: Callable[[float], float], guess: float, name: str) -> str:
    """An option's text t with forward(float(t)) == value exactly (config_from_args's
    conversion, e.g. degrees to radians): ``guess`` or a float a few ulps from it."""
    up = down = guess
    for _ in range(16):
        for cand in (up, down):
            if forward(cand) == value:
                return repr(cand)
        up, down = math.nextafter(up, math.inf), math.nextafter(down, -math.inf)
    raise ValueError(f"{name}: {value!r} cannot be given to sim-hw's options exactly")


def config_args(config: EngineConfig, profile: str = "ideal") -> list[str]:
    """The options that ``config_from_args`` turns back into ``config`` exactly: the one
    crossing of an EngineConfig into another process (``omburo sim-hw``).

    Parameters
    ----------
    config : EngineConfig
        The devices' configuration, ``profile`` applied (sim_hw/profile.py).
    profile : str
        The profile's spec (``Profile.to_spec``), given as ``--profile``.

    Returns
    -------
    list of str
        ``--NAME=VALUE`` options; angles in the options' degrees, each the float that
        converts back to the configuration's radians.

    Raises
    ------
    ValueError
        A field the options cannot describe (named), or a value no option text gives back
        exactly.
    """
    d = ImuModel()
    imu, deg = config.imu, math.radians
    roll, pitch = (_exact(v, deg, math.degrees(v), "imu bias") for v in imu.angle_bias_rad)
    t1, t2 = (_exact(v, deg, math.degrees(v), "initial state") for v in config.initial_state[:2])
    gamma, beta = (_exact(v, deg, math.degrees(v), "incline")
                   for v in (config.incline.gamma, config.incline.beta))  # fmt: skip
    args = [
        f"--seed={config.seed}",
        f"--imu-bias-deg={pitch},{roll}",  # sim-hw's order: pitch, roll (docs/model.md)
        f"--theta0-deg={t1},{t2}",
        f"--incline-deg={gamma}",
        f"--incline-azimuth-deg={beta}",
    ]
    if config.ids != (1, 2):
        args.append(f"--ids={config.ids[0]},{config.ids[1]}")
    if config.dxl_baud != 1_000_000:
        args.append(f"--dxl-baud={config.dxl_baud}")
    if config.imu_baud != 115200:
        args.append(f"--imu-baud={config.imu_baud}")
    if config.return_delay_value is not None:
        args.append(f"--return-delay={config.return_delay_value}")
    if config.imu_stream_at_startup:
        args.append("--imu-stream-at-startup")
    if any(imu.gyro_bias_rad_s):
        args.append("--gyro-bias-dps")
        args += [_exact(v, deg, math.degrees(v), "gyro bias") for v in imu.gyro_bias_rad_s]
    if imu.euler_noise_rad != d.euler_noise_rad:
        guess = imu.euler_noise_rad / d.euler_noise_rad
        scale = _exact(imu.euler_noise_rad, lambda v: d.euler_noise_rad * v, guess, "noise")
        args.append(f"--imu-noise={scale}")
    if imu.filter_lag_s != d.filter_lag_s:
        lag = _exact(imu.filter_lag_s, lambda v: v / 1000.0, imu.filter_lag_s * 1000.0, "lag")
        args.append(f"--filter-lag-ms={lag}")
    if config.hold_s > 0.0:
        args.append(f"--hold-s={config.hold_s!r}")
    for p in config.pushes:
        args.append("--push=" + ",".join(repr(v) for v in (p.t, p.duration_s, *p.force_N)))
    for f in config.device_faults:
        sid = "" if f.servo_id is None else f":{f.servo_id}"
        args.append(f"--fault={f.kind}{sid}@{f.t!r}")
    for link in ("dxl_rx", "dxl_tx", "imu_rx", "imu_tx"):
        faults: ByteFaults = getattr(config, f"{link}_faults")
        if faults != ByteFaults():
            spec = ",".join(f"{k}={v!r}" for k, v in dataclasses.asdict(faults).items())
            args.append(f"--{link.replace('_', '-')}-faults={spec}")
    if profile != "ideal":
        args.append(f"--profile={profile}")
    ours, paper = config.params.as_dict(), PAPER.as_dict()
    args += [f"--param={k}={v!r}" for k, v in ours.items() if v != paper[k]]
    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)
    back = config_from_args(parser.parse_args(args))
    if back != config:
        wrong = [f.name for f in dataclasses.fields(config)
                 if getattr(back, f.name) != getattr(config, f.name)]  # fmt: skip
        raise ValueError(f"sim-hw's options cannot describe the configuration's {', '.join(wrong)}")
    return args


def _apply_robot(args: argparse.Namespace) -> Robot:
    """The robot file (``--robot``): its servo IDs replace ``--ids`` for the checks below;
    the devices' power-on settings are applied by ``power_on`` (sim_hw/robot_file.py), the one
    mapping every path uses (simavr's too), so each key means the same here and there.
    The board's keys (USARTs, direction pin) describe the board, which sim-hw does not
    simulate: they are the virtual board's and the real board's (docs/robot-file.md)."""
    from ..robot_file import RobotFileError, load_robot

    try:
        robot = load_robot(args.robot)
    except RobotFileError as exc:
        raise ValueError(f"--robot {exc}") from None
    args.ids = robot.servos.ids
    return robot


def config_from_args(args: argparse.Namespace) -> EngineConfig:
    """The simulated robot the options describe, after the checks that span options.

    Raises
    ------
    ValueError
        One line naming the option: ``--control`` without ``--lockstep`` or at a path that
        is not a socket, a ``--fault`` on a servo ID that ``--ids`` does not list, a port
        option with ``--lockstep`` or naming nothing, a bad ``--robot`` file.
    """
    if args.lockstep:
        for opt, value in (("--dxl-port", args.dxl_port), ("--imu-port", args.imu_port),
                           ("--state-log", args.state_log)):  # fmt: skip
            if value is not None:
                raise ValueError(f"{opt}: real time only (a serial device has no lockstep)")
    for opt, value in (("--dxl-port", args.dxl_port), ("--imu-port", args.imu_port)):
        if value is not None and not os.path.exists(value):
            raise ValueError(f"{opt} {value}: no such device (is the adapter plugged in?)")
    robot = _apply_robot(args) if args.robot is not None else None
    if args.control is not None:
        if not args.lockstep:
            raise ValueError("--control: only with --lockstep (real time has no control socket)")
        check_control_path(args.control)
    for f in args.fault:
        if f.servo_id is not None and f.servo_id not in args.ids:
            raise ValueError(
                f"--fault {f.kind}:{f.servo_id}: no servo with ID {f.servo_id} "
                f"(--ids {args.ids[0]},{args.ids[1]})"
            )
    d = ImuModel()
    imu = ImuModel(
        # the device's own order is MIP's Euler angles': roll, pitch
        angle_bias_rad=(math.radians(args.imu_bias_deg[1]), math.radians(args.imu_bias_deg[0])),
        gyro_bias_rad_s=tuple(math.radians(v) for v in args.gyro_bias_dps),  # type: ignore[arg-type]
        gyro_noise_rad_s=d.gyro_noise_rad_s * args.imu_noise,
        accel_noise_g=d.accel_noise_g * args.imu_noise,
        euler_noise_rad=d.euler_noise_rad * args.imu_noise,
        filter_lag_s=args.filter_lag_ms / 1000.0,
    )
    t1, t2 = (math.radians(v) for v in args.theta0_deg)
    changes: dict[str, float] = {}
    for item in args.param:
        name, sep, text = item.partition("=")
        try:
            changes[name.strip()] = float(text) if sep else math.nan
        except ValueError:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE with a number") from None
    try:
        params = PAPER.with_changes(**changes)
    except ValueError as exc:
        raise ValueError(f"--param: {exc}") from None
    config = EngineConfig(
        seed=args.seed,
        params=params,
        ids=args.ids,
        dxl_baud=args.dxl_baud,
        imu_baud=args.imu_baud,
        incline=Incline.degrees(args.incline_deg, args.incline_azimuth_deg),
        initial_state=(t1, t2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        imu=imu,
        imu_stream_at_startup=args.imu_stream_at_startup,
        return_delay_value=args.return_delay,
        dxl_rx_faults=args.dxl_rx_faults,
        dxl_tx_faults=args.dxl_tx_faults,
        imu_rx_faults=args.imu_rx_faults,
        imu_tx_faults=args.imu_tx_faults,
        device_faults=tuple(args.fault),
        pushes=tuple(args.push),
        hold_s=args.hold_s,
    )
    try:
        profile = Profile.named(args.profile)
    except ValueError as exc:
        raise ValueError(f"--profile {exc}") from None
    config = apply_profile(profile, config)
    return config if robot is None else power_on(robot, config)


def serve(config: EngineConfig, lockstep: bool = False, control: str | None = None,
          out: TextIO | None = None, trace: bool = False, dxl_port: str | None = None,
          imu_port: str | None = None, state_log: str | None = None,
          watch: Callable[[float, list[float], tuple[float, float]], None] | None = None,
          ) -> int:  # fmt: skip
    """Open the ptys, print the JSON line (in real time once both devices answer), run
    until SIGINT/SIGTERM (or "stop").

    Parameters
    ----------
    config : EngineConfig
        The simulated robot.
    lockstep : bool
        Time moves only on the control socket's requests (sim_hw/runtime/lockstep.py).
    control : str or None
        The control socket's path (lockstep; None: one in the temporary directory).
    out : TextIO or None
        Where the JSON line goes (None: stdout).
    trace : bool
        Print the bytes on stderr.
    dxl_port, imu_port : str or None
        Existing serial devices for the bus and the IMU (real time only; None: a pty).
    state_log : str or None
        A file for the engine's true state (real time only; ``STATE_LOG_FIELDS``).
    watch : callable or None
        Handed (engine time s, state, wheel (x, y) m) every ``process.WATCH_S`` in real
        time (the live view of ``omburo sim-hw --foxglove``); it must not block.

    Returns
    -------
    int
        The exit status: 0; 1 when a given port cannot be opened (one line on stderr).
    """
    out = out or sys.stdout
    try:
        proc = DeviceProcess(config, sys.stderr if trace else None, dxl_port, imu_port,
                             state_log)  # fmt: skip
    except OSError as exc:
        print(f"sim-hw: {exc.strerror or exc}", file=sys.stderr, flush=True)
        return 1
    proc.watch = watch
    if not lockstep:
        for e in (proc.dxl, proc.imu):
            if isinstance(e, TtyEnd):
                for note in e.latency.notes or []:
                    print(f"sim-hw: {note}", file=sys.stderr, flush=True)

    def on_signal(*_: object) -> None:
        proc.stop()
        if proc.busy:  # a long advance or a wait for announced bytes: end it now
            proc.busy = False
            raise StopRequestedError

    def on_reset(*_: object) -> None:
        proc.reset_requested = True

    # the handlers stay after the return: a SIGTERM during shutdown is then harmless
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    signal.signal(RESET_SIGNAL, on_reset)
    server = None
    try:
        if lockstep:
            server = LockstepServer(proc, control)

        def announce(note: str | None = None) -> None:
            if note:
                print(f"sim-hw: {note}", file=sys.stderr, flush=True)
            out.write(json.dumps(proc.info()) + "\n")
            out.flush()

        if server is not None:
            announce()
            server.run()
        else:  # the ports once both devices answer (sim_hw/runtime/realtime_loop.py FirstAnswers)
            run_realtime(proc, ready=announce)
    except StopRequestedError:
        pass
    finally:
        if server is not None:
            server.close()
        proc.close()
    return 0


def main(argv: Sequence[str] | None = None, out: TextIO | None = None) -> int:
    parser = _Parser(prog="python -m omburo.sim_hw.runtime.cli", description=device_process.__doc__)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args)
    except ValueError as exc:
        print(f"sim-hw: {exc}", file=sys.stderr)
        return 2
    return serve(config, args.lockstep, args.control, out=out, trace=args.trace,
                 dxl_port=args.dxl_port, imu_port=args.imu_port,
                 state_log=args.state_log)  # fmt: skip


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # Leave without the interpreter's finalization: it restores the default signal
    # handlers, so a SIGTERM from a client closing us right after "stop" would otherwise
    # turn a clean shutdown into death by signal (exit status -15).
    os._exit(status)

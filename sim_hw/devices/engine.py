"""The simulated robot in one clock: plant, two MX-64 servos on a bus, a 3DM-GX4-25.

``Engine.advance_to(t)`` moves simulated time to ``t`` (seconds from power-on):

1. host bytes handed over with ``feed_dxl`` / ``feed_imu`` (stamped with their arrival
   times) are given to the devices in time order, each when simulated time reaches it;
2. the plant (sim_hw.plant.Plant, RK4) advances on a fixed 1 kHz grid with the servos'
   torques held over each step (zero-order hold), the torques coming from each servo's
   motor model at the start of the step;
3. at every grid point the IMU samples (its 1000 Hz base rate) and streams what is due;
4. device output is scheduled on its link at wire speed; ``take_dxl`` / ``take_imu`` hand
   over the bytes that have fully arrived by the present time.

Results depend only on the configuration, the seed and the stamped input, never on how
the calls to ``advance_to`` are sliced (the grid and the byte stamps fix every event).

Motors to plant (eq. 1, sim_hw.kinematics): the first ID drives the wheel, the second
the rollers; beta = beta_from_phi(phi), u = u_from_motor_torques(tau).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from omburo.protocol import dynamixel as dxl
from omburo.protocol import mx64

from .. import kinematics, sensors
from .._plant import ffi, lib
from ..omniwheel import Omniwheel
from ..params import PAPER, PlantParams
from ..plant import FLAT, ContactReport, Incline, Plant
from ..sensors import ImuModel, ImuReading, ImuSensor
from . import drivetrain, gx4
from .drivetrain import ServoImperfections
from .gx4 import FACTORY, Gx4, Gx4Config, Gx4Settings
from .motor import MotorModel
from .mx64 import (
    ALARM_BITS,
    POSITION_KD_NM_S_PER_RAD,
    POSITION_KP_NM_PER_RAD,
    REG,
    WHEEL_MODE_K_NM_S_PER_RAD,
    E,
    Measured,
    Mx64Bus,
    Mx64Servo,
    ServoMode,
)
from .wire import ByteFaults, Link

DeviceFaultKind = Literal[
    "servo_mute",  # the servo stops answering (and hearing)
    "servo_unmute",
    "servo_overload",  # the servo raises Overload (0x20) and holds it
    "servo_overheat",  # the servo raises Overheating (0x04) and holds it
    "servo_clear",  # forced alarms cleared
    "imu_mute",  # the IMU answers nothing and streams nothing
    "imu_unmute",
    "imu_stop_streaming",  # commands answered, no data
    "imu_resume_streaming",
    "imu_nan",  # the data fields carry NaN (a filter that diverged): frames stay valid
    "imu_sane",
]
SERVO_FAULTS = {"servo_mute", "servo_unmute", "servo_overload", "servo_overheat", "servo_clear"}
# Sensor noise is drawn this many grid steps at a time (12 normals a step, then the
# imperfections' own: sensors.ImuModel.extra_normals): the same numbers as drawing them at
# every step, as a numpy Generator's draws do not depend on how they are batched.
NOISE_BLOCK_STEPS = 4096
IMU_FAULTS = {
    "imu_mute",
    "imu_unmute",
    "imu_stop_streaming",
    "imu_resume_streaming",
    "imu_nan",
    "imu_sane",
}


@dataclass(frozen=True)
class DeviceFault:
    t: float  # simulated time at which it happens (s)
    kind: DeviceFaultKind
    servo_id: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in SERVO_FAULTS | IMU_FAULTS:
            raise ValueError(
                f"device fault {self.kind!r}: one of {sorted(SERVO_FAULTS | IMU_FAULTS)}"
            )
        if self.kind in SERVO_FAULTS and self.servo_id is None:
            raise ValueError(f"device fault {self.kind}: needs a servo ID")
        if not (math.isfinite(self.t) and self.t >= 0):
            raise ValueError(f"device fault time must be >= 0, got {self.t}")

    @classmethod
    def parse(cls, text: str) -> DeviceFault:
        """``KIND[:ID]@T``, e.g. ``servo_overload:1@2.5`` or ``imu_stop_streaming@1``."""
        head, sep, t_text = text.partition("@")
        kind, _, sid = head.partition(":")
        try:
            t = float(t_text) if sep else 0.0
            servo_id = int(sid) if sid else None
        except ValueError:
            raise ValueError(f"device fault {text!r}: expected KIND[:ID]@SECONDS") from None
        return cls(t, kind.strip(), servo_id)  # type: ignore[arg-type]


def baud_register(bps: float) -> int:
    """The Baud Rate (4) value for a bit rate (2,000,000 / (v + 1), or 250..252)."""
    for v in range(0, 253):
        if abs(mx64.baud_rate_bps(v) - bps) <= 1e-6 * bps:
            return v
    raise ValueError(f"dxl baud {bps}: not a rate the MX-64 offers (2,000,000/(v+1))")


@dataclass(frozen=True)
class Push:
    """A force on the body's centre of mass (ground frame, N) from t for duration_s."""

    t: float
    duration_s: float
    force_N: tuple[float, float, float]

    # Beyond any push a run means anything with (an assumption): 1e6 N on the 3.6 kg body
    # still integrates (issue 27: a fall, not an error), 1e300 N overflowed the plant; a
    # push starts and lasts at most TIME_MAX_S (11.6 days, beyond any run).
    FORCE_MAX_N = 1e6
    TIME_MAX_S = 1e6

    def __post_init__(self) -> None:
        values = (self.t, self.duration_s, *self.force_N)
        if len(self.force_N) != 3 or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in values
        ):
            raise ValueError(f"push: finite t, duration and 3 force components, got {self}")
        if not (0 <= self.t <= self.TIME_MAX_S and 0 < self.duration_s <= self.TIME_MAX_S):
            raise ValueError(
                f"push: 0 <= t <= {self.TIME_MAX_S:g} and 0 < duration <= {self.TIME_MAX_S:g},"
                f" got {self}"
            )
        if max(abs(f) for f in self.force_N) > self.FORCE_MAX_N:
            raise ValueError(f"push: forces within +-{self.FORCE_MAX_N:g} N, got {self}")

    @classmethod
    def parse(cls, text: str) -> Push:
        """``T,DURATION,FX,FY,FZ`` (s, s, N), e.g. ``8,0.1,6,0,0``."""
        try:
            t, d, fx, fy, fz = (float(v) for v in text.split(","))
        except (ValueError, OverflowError):
            raise ValueError(f"push {text!r}: expected T,DURATION,FX,FY,FZ") from None
        return cls(t, d, (fx, fy, fz))


@dataclass
class EngineConfig:
    seed: int = 0
    ids: tuple[int, int] = (1, 2)  # wheel servo, roller servo
    dxl_baud: int = 1_000_000
    imu_baud: int = 115200
    params: PlantParams = PAPER
    incline: Incline = FLAT
    initial_state: tuple[float, ...] = (0.0,) * 8
    imu: ImuModel = field(default_factory=ImuModel)
    omniwheel: Omniwheel = field(default_factory=Omniwheel)  # off: the paper's smooth wheel
    imu_stream_at_startup: bool = False
    return_delay_value: int | None = None  # Return Delay Time (5) at power-on; None: table's
    # The servos' EEPROM at power-on beyond the table's initial values: (register key,
    # value) pairs, e.g. both Angle Limits 0 for wheel mode (a robot file, sim_hw/robot.py)
    servo_eeprom: tuple[tuple[str, int], ...] = ()
    # The GX4-25's saved filter format [(descriptor, decimation)]; None: the factory's
    imu_filter_format: tuple[tuple[int, int], ...] | None = None
    # How the devices are mounted (robot file; sim_hw/robot.py): per servo +1 or -1
    # (mirrored, Mx64Servo.direction), the IMU's mounting (sim_hw/sensors.py MOUNTINGS)
    servo_directions: tuple[int, int] = (1, 1)
    imu_mounting: str = sensors.DEFAULT_MOUNTING
    dxl_rx_faults: ByteFaults = field(default_factory=ByteFaults)
    dxl_tx_faults: ByteFaults = field(default_factory=ByteFaults)
    imu_rx_faults: ByteFaults = field(default_factory=ByteFaults)
    imu_tx_faults: ByteFaults = field(default_factory=ByteFaults)
    device_faults: tuple[DeviceFault, ...] = ()
    pushes: tuple[Push, ...] = ()  # forces on the body (disturbance rejection, Section V-B)
    # A held start: until hold_s (s) a hand holds the body at its initial attitude, the
    # wheel and the roller drive free to turn on the ground (plant_params_t.held); then it
    # is released. 0: released at t = 0, the paper's start.
    hold_s: float = 0.0
    fall_angle_rad: float = math.radians(80.0)  # beyond it the body lies on the ground
    # the servo side's imperfections (drive train, servo control, roller drive, battery);
    # the default is the ideal servo (sim_hw/profile.py applies a profile's values)
    servo: ServoImperfections = field(default_factory=ServoImperfections)

    def __post_init__(self) -> None:
        if len(self.ids) != 2 or len(set(self.ids)) != 2:
            raise ValueError(f"ids: two different servo IDs (wheel, roller), got {self.ids}")
        for i in self.ids:
            if not 0 <= i <= 253:
                raise ValueError(f"servo ID {i}: must be 0..253")
        baud_register(self.dxl_baud)
        if len(self.initial_state) != 8:
            raise ValueError("initial_state: 8 numbers")
        if len(self.servo_directions) != 2 or set(self.servo_directions) - {1, -1}:
            raise ValueError(f"servo_directions: two of 1 or -1, got {self.servo_directions}")
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0.0):
            raise ValueError(f"hold_s: a time >= 0 (s), got {self.hold_s}")
        if self.imu_mounting not in sensors.MOUNTINGS:
            raise ValueError(f"imu_mounting: {self.imu_mounting!r} is not in sensors.MOUNTINGS")


class Engine:
    """The injectable-clock simulation (no ptys): feed bytes, advance, take bytes.

    ``bus``: "c" (the default) runs the servos' bus in C (sim_hw/csrc/dxl_bus.c) where it
    applies: no faults on the bus's output bytes (those need the Python model, which then
    runs; a servo fault sets the servo's state, which both read); "python": the reference
    model (sim_hw/devices/mx64.py) always.
    Both give the same bytes at the same times (tests/sim_hw/test_dxl_bus_c.py).

    ``loop``: "c" (the default) runs ``advance_until_output`` and ``advance_to`` in C
    (sim_hw/csrc/engine.c) while the C bus runs, the IMU link's output has no byte faults
    and nothing watches the GX4's packets (``Gx4.on_packet``); it hands each step it does
    not model back to the Python loop (a MIP command, a device fault, a packet the C bus
    leaves to Python). "python": the Python loop, the reference, always. Both give the same
    run to the bit (tests/sim_hw/test_engine_c.py)."""

    bus_model = "c"
    loop_model = "c"

    def __init__(
        self, config: EngineConfig | None = None, bus: str | None = None, loop: str | None = None
    ) -> None:
        self.config = cfg = config or EngineConfig()
        root = np.random.default_rng(cfg.seed)
        dxl_rng, imu_rng, sensor_rng = root.spawn(3)
        self.plant = Plant(cfg.params, cfg.incline, omniwheel=cfg.omniwheel)
        self.dt = self.plant.dt
        # the grid's state lives in C (sim_grid_t); self.state is a view of its numbers, as
        # are tau and u (the last step's motor torques and generalized forces)
        self._grid = g = ffi.new("sim_grid_t *")
        self.state = np.frombuffer(ffi.buffer(g.state), dtype=np.float64)
        self.state[:] = cfg.initial_state
        self.tau = np.frombuffer(ffi.buffer(g.tau), dtype=np.float64)
        self.u = np.frombuffer(ffi.buffer(g.u), dtype=np.float64)
        # the clock lives in the C loop's struct (engine_t): t and k are views of it
        self._ce = ce = ffi.new("engine_t *")
        ce.dt = self.dt
        self.k = 0  # grid index: plant time = k * dt
        self.t = 0.0
        self.dxl_link = Link("dxl", cfg.dxl_baud, cfg.dxl_rx_faults, cfg.dxl_tx_faults, dxl_rng)
        self.imu_link = Link("imu", cfg.imu_baud, cfg.imu_rx_faults, cfg.imu_tx_faults, imu_rng)
        model = MotorModel()
        breg = baud_register(cfg.dxl_baud)
        self._servos = [
            Mx64Servo(i, breg, model, model.motor.battery_V, direction=d)
            for i, d in zip(cfg.ids, cfg.servo_directions, strict=True)
        ]
        # each servo's motor state lives in the C grid's laws (servo_law_t[2]): one copy
        self._laws = ffi.new("servo_law_t[2]")
        for k, s in enumerate(self._servos):
            s.bind(self._laws + k, self._laws)
        for k, s in enumerate(self.servos):  # the second servo drives the rollers
            s.drive = cfg.servo.drive(roller=k == 1, dt=self.dt)
        beta0 = (self.state[2], self.state[3] / cfg.params.n - self.state[2])
        for s, b in zip(self.servos, beta0, strict=True):  # the gear starts centred
            s.drive_state.theta_m = float(b)
        if cfg.return_delay_value is not None:
            for s in self.servos:
                s.image[mx64.BY_KEY["return_delay_time"].address] = cfg.return_delay_value
        for key, value in cfg.servo_eeprom:
            reg = mx64.BY_KEY[key]
            for s in self.servos:
                s.image[reg.address : reg.address + reg.size] = value.to_bytes(reg.size, "little")
        self._bus = Mx64Bus(self._servos, self.dxl_link)
        startup = None
        if cfg.imu_filter_format is not None:
            on = cfg.imu_stream_at_startup
            startup = Gx4Settings(FACTORY.imu_format, cfg.imu_filter_format, on, on, cfg.imu_baud)
        self.imu = Gx4(
            self.imu_link,
            Gx4Config(
                cfg.imu_baud,
                stream_at_startup=cfg.imu_stream_at_startup,
                startup=startup,
                mounting=cfg.imu_mounting,
            ),
        )
        self.imu.reading_source = self.imu_reading  # what a MIP poll reports now
        self.sensor_rng = sensor_rng
        self._contact: ContactReport | None = None
        self._contact_k, self._contact_at_k = -1, None  # the grid's report, built once
        self.fallen = False
        self._faults = sorted(cfg.device_faults, key=lambda f: f.t)
        ce.t_fault = self._faults[0].t if self._faults else math.inf
        # push boundaries: the force on the body changes only at these times
        # the steps' edges: where a push's force changes, and the release of a held body
        edges = {e for p in cfg.pushes for e in (p.t, p.t + p.duration_s)}
        self._push_edges = sorted(edges | ({cfg.hold_s} if cfg.hold_s > 0.0 else set()))
        self._init_grid()
        for s in self.servos:
            s.refresh(self._measure(s), 0.0)
        bus = self.bus_model if bus is None else bus
        if bus not in ("c", "python"):
            raise ValueError(f"bus: 'c' or 'python', got {bus!r}")
        c_applies = not cfg.dxl_tx_faults.active  # faults on its output: Link.send's
        self._cbus: _CBus | None = _CBus(self) if bus == "c" and c_applies else None
        loop = self.loop_model if loop is None else loop
        if loop not in ("c", "python"):
            raise ValueError(f"loop: 'c' or 'python', got {loop!r}")
        self._c_loop = loop == "c" and self._cbus is not None and not cfg.imu_tx_faults.active
        self._init_c_loop()

    # -- what the C loop holds (engine_t), seen from Python
    @property
    def t(self) -> float:
        """Simulated time (s from power-on)."""
        return self._ce.t

    @t.setter
    def t(self, value: float) -> None:
        self._ce.t = value

    @property
    def k(self) -> int:
        """The grid index: plant time k dt."""
        return self._ce.k

    @k.setter
    def k(self, value: int) -> None:
        self._ce.k = value

    @property
    def fallen(self) -> bool:
        """The body lies on the ground."""
        return bool(self._grid.fallen)

    @fallen.setter
    def fallen(self, value: bool) -> None:
        self._grid.fallen = int(value)

    @property
    def contact(self) -> ContactReport | None:
        """What the last grid step saw at the contact (None before the first)."""
        g = self._grid
        if not g.has_contact:
            return self._contact
        k = self._ce.k  # only a grid step changes it, and every step moves k
        if self._contact_k != k:
            self._contact_k, self._contact_at_k = k, self.plant.report(g.contact)
        return self._contact_at_k

    @contact.setter
    def contact(self, value: ContactReport | None) -> None:
        self._contact = value

    @property
    def servos(self) -> list[Mx64Servo]:
        """The two MX-64s (wheel, rollers): their state is the C's (laws, bus)."""
        return self._servos

    @property
    def bus(self) -> Mx64Bus:
        """The Python bus (its counters and the servos' tables are the C bus's)."""
        return self._bus

    def _init_c_loop(self) -> None:
        ce, cfg = self._ce, self.config
        if not self._c_loop:
            return
        ce.plant, ce.grid, ce.laws, ce.imu = (
            self.plant.c_params,
            self._grid,
            self._laws,
            self._imu_model,
        )
        ce.f_body = self._f_body
        ce.dxl, ce.imu_link = self.dxl_link.c, self.imu_link.c
        if self._cbus is not None:
            ce.tab, ce.bus = self._cbus.tab, self._cbus.c
        pushes = [v for p in cfg.pushes for v in (p.t, p.t + p.duration_s, *p.force_N)]
        self._push_table = ffi.new("double[]", pushes or [0.0])
        self._edge_table = ffi.new("double[]", self._push_edges or [0.0])
        ce.push, ce.n_push = self._push_table, len(cfg.pushes)
        ce.edge, ce.n_edge = self._edge_table, len(self._push_edges)
        ce.hold_s = cfg.hold_s
        ce.filter_per = gx4.IMU_BASE_RATE_HZ // gx4.FILTER_BASE_RATE_HZ
        ce.imu_set, ce.filter_set, ce.filter_valid = 0x80, 0x82, 1  # vector_data_packet's
        ce.max_backlog = gx4.MAX_BACKLOG_S
        self._gx4_key: tuple[Any, ...] | None = None
        self._gx4_fits = True
        self.imu.stats_source = self._add_c_stats

    def _add_c_stats(self, stats: gx4.Gx4Stats) -> None:
        ce = self._ce
        if ce.imu_packets or ce.filter_packets or ce.overruns:
            stats.imu_packets += ce.imu_packets
            stats.filter_packets += ce.filter_packets
            stats.overruns += ce.overruns
            ce.imu_packets = ce.filter_packets = ce.overruns = 0

    def _arm_gx4(self, key: tuple[Any, ...]) -> None:
        """The GX4's present settings to the C loop (only commands and faults change them)."""
        imu, ce = self.imu, self._ce
        cur = imu.current
        periods = imu.packet_periods()
        self._gx4_key = key
        self._gx4_fits = max(len(cur.imu_format), len(cur.filter_format), len(periods)) <= (
            lib.ENG_FMT_MAX
        )
        if not self._gx4_fits:
            return
        ce.streaming = int(imu.streaming)
        ce.imu_stream, ce.filter_stream = int(cur.imu_stream), int(cur.filter_stream)
        ce.nan_values = int(imu.nan_values)
        ce.emit_c = int(not imu.remounts)  # the mounting's turn (numpy) stays in Python
        for n_name, fmt, d_name, dec_name, at_name, dset in (
            ("n_imu", cur.imu_format, "imu_desc", "imu_dec", "imu_at", 0x80),
            ("n_filter", cur.filter_format, "filter_desc", "filter_dec", "filter_at", 0x82),
        ):
            setattr(ce, n_name, len(fmt))
            desc, dec, at = getattr(ce, d_name), getattr(ce, dec_name), getattr(ce, at_name)
            for i, (d, n) in enumerate(fmt):
                desc[i], dec[i] = d, n
                at[i] = 3 * _READING_FIELDS.index(gx4.FIELD_READING[dset, d])
        ce.n_periods = len(periods)
        for i, n in enumerate(periods):
            ce.periods[i] = n

    def _c_ready(self) -> bool:
        """Whether the C loop applies now (the GX4's present settings armed in it)."""
        if not self._c_loop or self._cbus is None or self.imu.on_packet is not None:
            return False
        imu = self.imu
        key = (imu.current, imu.idle, imu.muted, imu.stream_stopped, imu.nan_values)
        if key != self._gx4_key:
            self._arm_gx4(key)
        return self._gx4_fits

    def _service(self, rc: int) -> bool:
        """What the C loop returned for: True if Python runs (or ends) the iteration."""
        ce = self._ce
        if rc == _ENG_NOISE:
            self._new_noise_block()
            return False
        if rc == _ENG_ROOM:
            self.dxl_link.make_out_room(2 * lib.ENG_ROOM_DXL)
            self.imu_link.make_out_room(2 * lib.ENG_ROOM_IMU)
            return False
        if rc == _ENG_EMIT:  # as _steps ends: what the GX4 streams at this tick
            k = self.k
            self.imu.tick(k, k * self.dt, self.imu_reading())
            return False
        if ce.fallback:
            ce.fallback = 0
            cb = self._cbus
            assert cb is not None
            cb._python_packet(bytes(ffi.buffer(cb.c.fallback, cb.c.fallback_at)), cb.c.t)
        return rc == _ENG_PYTHON or ce.phase != lib.ENG_PH_HOPS

    # -- inputs and outputs
    def feed_dxl(self, data: bytes, start: float | None = None, end: float | None = None):
        self.dxl_link.receive(data, start, end)

    def feed_imu(self, data: bytes, start: float | None = None, end: float | None = None):
        self.imu_link.receive(data, start, end)

    def take_dxl(self) -> bytes:
        return self.dxl_link.take_output(self.t)[0]

    def take_imu(self) -> bytes:
        return self.imu_link.take_output(self.t)[0]

    def next_event_time(self) -> float:
        """The earliest time something will happen (a byte to release, a grid step)."""
        return min(
            (self.k + 1) * self.dt,
            self.dxl_link.next_output_time(),
            self.imu_link.next_output_time(),
            self.dxl_link.next_input_time(),
            self.imu_link.next_input_time(),
        )

    def quiet_until(self) -> float:
        """No device output arrives before this time unless the host sends more bytes (a
        lower bound): the output queued now, and the first byte of the IMU's next packet
        (its grid point, behind what the link still sends). Host bytes already received
        or a pending fault may bring output: their times bound it too."""
        if self._c_ready():
            return lib.eng_quiet_until(self._ce)
        return min(
            self.dxl_link.next_output_time(), self.imu_link.next_output_time(), self._unasked()
        )

    def next_output_start(self, bus_packet_end: float) -> float:
        """The earliest time device output can be queued (its first byte then starts no
        earlier), for a caller that knows where its own bus bytes end packets:
        ``bus_packet_end`` is the arrival of the next such byte (inf: none), as the servos
        answer only a whole packet. The other bounds: the IMU's next host byte, the next
        fault, the grid point of the IMU's next packet. A lower bound: the devices have to
        be met there (an AVR co-simulation, sim_hw/avr_bridge.py)."""
        if self._c_ready():
            return lib.eng_next_output_start(self._ce, bus_packet_end)
        t = min(
            bus_packet_end,
            self.imu_link.next_input_time(),
            self._faults[0].t if self._faults else math.inf,
        )
        k = self.imu.next_emission(self.k)
        if k is not None:
            t = min(t, k * self.dt)
        return t

    def next_release_time(self) -> float:
        """When a real-time loop has to look again if no host byte comes: the end of the
        next burst of queued output (its bytes go to the host together, as a lockstep
        client gets them), or the earliest the IMU's next packet, a fault or a host byte
        still on the wire can change what is queued."""
        if self._c_ready():
            return lib.eng_next_release_time(self._ce)
        return min(self.dxl_link.burst_end(), self.imu_link.burst_end(), self._unasked())

    def _unasked(self) -> float:
        """The earliest time output can be queued without a new host byte."""
        t = min(
            self.dxl_link.next_input_time(),
            self.imu_link.next_input_time(),
            self._faults[0].t if self._faults else math.inf,
        )
        k = self.imu.next_emission(self.k)
        if k is not None:  # faults on the link only delay or drop bytes after this
            link = self.imu_link
            t = min(t, max(k * self.dt, link.tx_free) + link.byte_time)
        return t

    # -- the clock
    def advance_to(self, t: float) -> None:
        if not t >= self.t:
            raise ValueError(f"advance_to({t}): time runs forward only (now {self.t})")
        ce = self._ce
        while self._c_ready():
            rc = lib.eng_advance_to(ce, t)
            if rc == _ENG_DONE:
                return
            if self._service(rc) and self._py_advance_to(t, once=True):
                return
        self._py_advance_to(t)

    def _py_advance_to(self, t: float, once: bool = False) -> bool:
        """advance_to's loop in Python (the reference); ``once``: one iteration. True
        when t is reached."""
        while True:
            g_next = (self.k + 1) * self.dt
            self._events_until(min(t, g_next))
            if g_next > t:
                self.t = t
                return True
            self._steps(self._stretch(t))
            if once:
                return False

    def advance_until_output(self, t_max: float) -> float:
        """Advance until some device output has fully arrived, then to the end of that
        burst (its bytes back to back on the wire), or to ``t_max``; returns the time
        reached. A lockstep client calls its firmware at exactly the moments bytes arrive,
        without stepping through the quiet time in between.

        Time moves in hops to the next grid point, output byte or input byte, whichever
        is first, and stops at the first hop where output has arrived; a run of hops
        that are grid points with nothing else due is one stretch of grid steps."""
        if not t_max >= self.t:
            raise ValueError(f"advance_until_output({t_max}): time runs forward only")
        ce = self._ce
        while self._c_ready():
            rc = lib.eng_until_output(ce, t_max)
            if rc == _ENG_DONE:
                return self.t
            final, target, finish = ce.final, ce.target, rc == _ENG_FINISH
            if not self._service(rc):
                if final:
                    self.advance_to(target)
                    return self.t
                continue
            if final:  # in the last advance_to(target): Python's iteration, then on
                self._py_advance_to(target, once=True)
                self.advance_to(target)
                return self.t
            if ce.phase == lib.ENG_PH_UNTIL and finish:
                self._finish_hop(ce.hop, ce.out, ce.g_next, t_max)
            elif ce.phase == lib.ENG_PH_UNTIL:
                reached = self._py_until_output(t_max, once=True)
                if reached is not None:
                    return reached
        result = self._py_until_output(t_max)
        assert result is not None
        return result

    def _finish_hop(self, hop: float, out: float, g_next: float, t_max: float) -> None:
        """The rest of an iteration of advance_until_output the C began (its events up to
        ``hop``, then the stretch), as the Python loop goes on."""
        self._events_until(hop)
        if g_next <= hop:
            self._steps(self._stretch(min(out, t_max)))
            hop = self.k * self.dt
        self.t = hop

    def _py_until_output(self, t_max: float, once: bool = False) -> float | None:
        """advance_until_output's loop in Python (the reference); ``once``: one iteration,
        None if t_max is not reached and no output has arrived."""
        dxl, imu = self.dxl_link, self.imu_link
        while self.t < t_max:
            o_dxl, o_imu = dxl.next_output_time(), imu.next_output_time()
            if o_dxl <= self.t or o_imu <= self.t:  # output has arrived
                arrived = [x for x, o in ((dxl, o_dxl), (imu, o_imu)) if o <= self.t]
                end = max(link.burst_end() for link in arrived)
                self.advance_to(min(max(end, self.t), t_max))
                return self.t
            out = min(o_dxl, o_imu)
            g_next = (self.k + 1) * self.dt
            t_in = min(dxl.next_input_time(), imu.next_input_time())
            if t_in < g_next and t_in <= out and t_in <= t_max:
                self._input_hops(g_next, min(out, t_max))
                continue
            hop = min(g_next, out, t_in, t_max)
            self._events_until(hop)
            if g_next <= hop:
                self._steps(self._stretch(min(out, t_max)))
                hop = self.k * self.dt
            self.t = hop
            if once:
                return None
        return self.t

    def _input_hops(self, g_next: float, bound: float) -> None:
        """advance_until_output's hops to host bytes, one after another, while each next
        byte comes before the next grid point and no later than ``bound`` (the first
        output's arrival, t_max) and no output has arrived: the same hops, less looping.
        A run of bus bytes with nothing else due before them (no fault, no IMU byte) goes
        straight to the bus, byte by byte, checking for output after each packet."""
        dxl, imu = self.dxl_link, self.imu_link
        while True:
            t_dxl, t_imu = dxl.next_input_time(), imu.next_input_time()
            t_in = min(t_dxl, t_imu)
            if not (t_in < g_next and t_in <= bound):
                return
            t_fault = self._faults[0].t if self._faults else math.inf
            if t_dxl < t_imu and t_dxl < t_fault and self._cbus is not None:
                rc, bound = self._cbus.take(min(g_next, t_imu, t_fault), bound, True)
                if rc == _DXL_OUTPUT:
                    return
                continue
            if t_dxl < t_imu and t_dxl < t_fault:
                hard = min(g_next, t_imu, t_fault)
                on_byte, measure = self.bus.on_byte, self._measure
                while (t := dxl.next_input_time()) < hard and t <= bound:
                    t_packet = self.bus.take_packet(dxl, hard, bound, measure)
                    if t_packet is not None:  # a whole packet: its hops at once
                        self.t = t = t_packet
                        handled = True
                    else:
                        _, b = dxl.pop_input(t)  # type: ignore[misc]
                        self.t = t
                        handled = on_byte(t, b, measure)
                    if handled:
                        out = min(dxl.next_output_time(), imu.next_output_time())
                        if out <= t:
                            return
                        bound = min(bound, out)
                continue
            self._events_until(t_in)
            self.t = t_in
            out = min(dxl.next_output_time(), imu.next_output_time())
            if out <= t_in:
                return
            bound = min(bound, out)

    def _grid_index(self, t: float, strict: bool) -> int:
        """The largest grid index j with j dt <= t (j dt < t if strict), t >= 0."""
        if t == math.inf:
            return 1 << 62
        dt = self.dt
        j = int(t / dt)
        while (j + 1) * dt < t or (not strict and (j + 1) * dt == t):
            j += 1
        while j > 0 and (j * dt > t or (strict and j * dt == t)):
            j -= 1
        return j

    def _stretch(self, limit: float) -> int:
        """How many grid steps from now run with nothing between them: the first is due;
        each further one needs its grid point at or before ``limit``, no fault or host byte
        at or before it (they come before the step), the same push force over it, and no
        IMU packet due before it (the packet takes the step's sample)."""
        k = self.k
        events = min(
            self._faults[0].t if self._faults else math.inf,
            self.dxl_link.next_input_time(),
            self.imu_link.next_input_time(),
        )
        n = min(self._grid_index(limit, False), self._grid_index(events, True)) - k
        t0 = k * self.dt
        edge = next((e for e in self._push_edges if e > t0), math.inf)
        n = min(n, self._grid_index(edge, True) - k + 1)  # steps starting before the edge
        emit = self.imu.next_emission(k)
        if emit is not None:
            n = min(n, emit - k)
        return max(1, n)

    def _events_until(self, limit: float) -> None:
        while self._faults and self._faults[0].t <= limit:
            self._apply_fault(self._faults.pop(0))
            self._ce.t_fault = self._faults[0].t if self._faults else math.inf
        if self._cbus is not None and self.dxl_link.next_input_time() <= limit:
            self._cbus.take(math.inf, limit, False)
        for link, handle in ((self.dxl_link, self._dxl_byte), (self.imu_link, self._imu_byte)):
            while (item := link.pop_input(limit)) is not None:
                handle(*item)

    def _dxl_byte(self, t: float, b: int) -> None:
        self.bus.on_byte(t, b, self._measure)

    def _imu_byte(self, t: float, b: int) -> None:
        self.imu.on_byte(t, b)

    def _apply_fault(self, f: DeviceFault) -> None:
        if f.kind in SERVO_FAULTS:
            for s in self.servos:
                if s.servo_id == f.servo_id:
                    match f.kind:
                        case "servo_mute":
                            s.muted = True
                        case "servo_unmute":
                            s.muted = False
                        case "servo_overload":
                            s.forced_alarm |= 0x20
                        case "servo_overheat":
                            s.forced_alarm |= 0x04
                        case "servo_clear":
                            s.forced_alarm &= ~ALARM_BITS
            return
        match f.kind:
            case "imu_mute":
                self.imu.muted = True
            case "imu_unmute":
                self.imu.muted = False
            case "imu_stop_streaming":
                self.imu.stream_stopped = True
            case "imu_resume_streaming":
                self.imu.stream_stopped = False
            case "imu_nan":
                self.imu.nan_values = True
            case "imu_sane":
                self.imu.nan_values = False

    def inject(self, fault: DeviceFault) -> None:
        """Add a device fault at run time (it applies when its time comes)."""
        self._faults.append(fault)
        self._faults.sort(key=lambda f: f.t)
        self._ce.t_fault = self._faults[0].t

    def reset_upright(self) -> None:
        """Stand the robot up where it lies, at rest (``omburo sim-hw``'s reset).

        The body turns about the axles with the wheel and the rollers held on the ground:
        theta1, theta2 and every rate become 0 and each wheel keeps its angle on the floor
        (phi + theta), so the contact point stays put and the servos see their shafts
        turn by the tilt. The fall is forgotten; the servos, the IMU's settings and the
        time are unchanged, the acceleration estimate and the filter lag start again.
        """
        s = self.state
        for i in (0, 1):  # wheel_xy = (R (theta1 + phi1), r (theta2 + phi2)) is kept
            s[2 + i] = s[2 + i] + s[i] if math.isfinite(s[2 + i] + s[i]) else 0.0
            s[i] = 0.0
        s[4:] = 0.0
        self.fallen = False
        self.contact = None
        self._restart_grid()

    def _restart_grid(self) -> None:
        g = self._grid
        g.fallen, g.has_contact, g.n_body = 0, 0, 1
        for k, v in enumerate(self._body_position()):
            g.body[0][k] = v
            g.accel[k] = 0.0
        self._imu_model.has_lag = 0  # the lags restart from the next sample

    # -- plant and motors
    def beta(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.config.params
        return (
            kinematics.beta_from_phi(p, self.state[2:4]),
            kinematics.beta_from_phi(p, self.state[6:8]),
        )

    def _measure(self, s: Mx64Servo) -> Measured:
        # kinematics.beta_from_phi in scalars: beta = [phi1, phi2 / n - phi1]
        x = self.state
        if s is self.servos[0]:
            return Measured(float(x[2]), float(x[6]))
        n = self.config.params.n
        return Measured(float(x[3] / n - x[2]), float(x[7] / n - x[6]))

    def _body_position(self) -> np.ndarray:
        return self.plant.positions(self.state[:4])["body"]

    def _force(self) -> tuple[float, float, float] | None:
        """The push on the body over the step that starts now (the last one listed wins)."""
        t0 = self.k * self.dt
        force = None
        for push in self.config.pushes:
            if push.t <= t0 < push.t + push.duration_s:
                force = push.force_N
        return force

    # -- the grid steps in C (sim_grid_steps in sim_hw/csrc/plant.c)
    def _init_grid(self) -> None:
        cfg = self.config
        g = self._grid
        g.n = cfg.params.n
        g.fall_angle = cfg.fall_angle_rad
        g.n_body = 1
        for k, v in enumerate(self._body_position()):
            g.body[0][k] = v
        for law, s in zip(self._laws, self.servos, strict=True):
            m = s.model
            th = m.thermal
            law.stall, law.no_load_speed, law.k_t = m.stall_torque, m.no_load_speed, m.k_t
            law.ambient, law.r_thermal = th.ambient_C, th.resistance_K_per_W
            law.winding_r = m.winding_resistance
            law.heat_decay = 1.0 - math.exp(-self.dt / th.time_constant_s)  # MotorModel.heat
            law.k_wheel = WHEEL_MODE_K_NM_S_PER_RAD
            law.kd = POSITION_KD_NM_S_PER_RAD
            self._init_drive(law, s)
        self._laws[0].battery = int(cfg.servo.battery_resistance_ohm > 0.0)
        imu = self._imu_model = ffi.new("imu_model_t *")
        model = cfg.imu
        ned = sensors.ned_ground(cfg.incline.gamma, cfg.incline.beta)
        for i in range(3):
            for j in range(3):
                imu.ned_ground[3 * i + j] = ned[i][j]
                imu.r_body_imu[3 * i + j] = sensors.R_BODY_IMU[i, j]
        up = sensors.ground_in_world(cfg.incline).T @ np.array([0.0, 0.0, 1.0])
        for i in range(3):
            imu.up[i] = up[i]
            imu.gyro_bias[i] = model.gyro_bias_rad_s[i]
        imu.g, imu.g0 = cfg.params.g, sensors.G0
        imu.angle_bias[0], imu.angle_bias[1] = model.angle_bias_rad
        imu.accel_noise, imu.gyro_noise = model.sigmas(self.dt)
        imu.euler_noise = model.euler_noise_rad
        # the data sheet's errors (sensors.ImuBias, ImuFilter), as ImuSensor sets them up
        imu.noise_at = 12
        imu.dt = self.dt
        if model.bias.enabled:  # power-on draws come first, as in ImuSensor.__init__
            imu.bias_on = 1
            turn_on, in_run = model.bias.initial(self.sensor_rng, self.dt)
            imu.bias_decay, _, (imu.bias_drive[0], imu.bias_drive[1]) = model.bias.process(self.dt)
            for i in range(6):
                imu.turn_on[i], imu.in_run[i] = turn_on[i], in_run[i]
        if model.tilt_filter.enabled:
            imu.tilt_on = 1
            imu.tilt_k = model.tilt_filter.gain(self.dt)
        self._noise_per_step = g.noise_per_step = 12 + model.extra_normals()
        for name, lag in (("imu_euler", model.imu_euler_lag_s), ("filter", model.filter_lag_s)):
            setattr(imu, f"lag_{name}", int(lag > 0.0))  # sensors.ImuSensor._lag
            setattr(imu, f"k_{name}", 1.0 - math.exp(-self.dt / lag) if lag > 0.0 else 0.0)
        self._f_body = ffi.new("double[3]")
        self._noise = np.empty(0)  # the block of sensor noise (engine_t's noise points in)

    def _init_drive(self, law: Any, s: Mx64Servo) -> None:
        """servo_law_t's drive fields from the servo's DriveParams and state."""
        imp, motor = self.config.servo, s.model.motor
        law.battery_r, law.standby = imp.battery_resistance_ohm, imp.standby_current_A
        law.v_nominal = motor.battery_V
        law.stall_12, law.stall_14v8 = motor.stall_torque_12V_Nm, motor.stall_torque_14V8_Nm
        law.rpm_12, law.rpm_14v8 = motor.no_load_rpm_12V, motor.no_load_rpm_14V8
        p = s.drive
        law.drive = int(p is not None)
        if p is None:
            return
        drivetrain.put_drive(law, p)

    def _steps(self, n: int) -> None:
        """n grid steps (a stretch with nothing due between them, see _stretch)."""
        per_step = self._noise_per_step
        ce = self._ce
        if ce.noise_at == ce.noise_len:
            self._new_noise_block()
        n = min(n, (ce.noise_len - ce.noise_at) // per_step)
        cb = self._cbus
        for i, (law, s) in enumerate(zip(self._laws, self.servos, strict=True)):
            # the law follows from the control table and the forced alarms: only a bus
            # write or a fault changes them, so it is worked out again only then
            if cb is not None:  # the same in C (dxl_bus.c), over the C bus's tables
                lib.dxl_servo_law(cb.tab, cb.c, i, self._laws + i)
                law.cut = 0
                continue
            key = s.law_inputs()
            if key != s.law_key:
                if s.steady_alarm_bits() & s.get("shutdown"):  # as Mx64Servo.step does
                    s.set("torque_enable", 0)
                    key = s.law_inputs()
                rule = s.law()
                law.mode = int(rule.mode)
                law.tau_goal, law.w_goal, law.kp = rule.tau_goal, rule.w_goal, rule.kp
                law.goal_counts, law.cap, law.p_gain = rule.goal_counts, rule.cap, rule.p_gain
                law.w_max = rule.w_max
                law.overheat_cut = int(bool(s.get("shutdown") & E.OVERHEATING))
                law.temperature_limit = s.get("temperature_limit")
                s.law_key = key
            law.cut = 0
        f = self._force() or (0.0, 0.0, 0.0)
        self._f_body[0], self._f_body[1], self._f_body[2] = f
        g = self._grid
        self._hold()
        lib.sim_grid_steps(self.plant.c_params, g, self._laws, self._imu_model, self._f_body,
                           ce.noise + ce.noise_at, self.dt, n)  # fmt: skip
        ce.noise_at += per_step * n
        self.k += n
        for i, (law, s) in enumerate(zip(self._laws, self.servos, strict=True)):
            if law.cut:
                law.mode = int(ServoMode.OFF)
                if cb is not None:
                    lib.dxl_servo_cut(cb.tab, cb.c, i)
                else:
                    s.set("torque_enable", 0)
                    s.law_key = s.law_inputs()
        # tau, u, fallen and contact are views of the grid's (sim_grid_t)
        if self.imu.next_emission(self.k - 1) == self.k:
            r = ffi.unpack(g.reading, 15)  # Python floats: the same numbers the GX4 packs
            self.imu.tick(self.k, self.k * self.dt,
                          ImuReading(r[0:3], r[3:6], r[6:9], r[9:12], r[12:15]))  # fmt: skip

    def _hold(self) -> None:
        """The body held while the step starting now starts before ``hold_s`` (a stretch
        ends at the release: it is one of ``_push_edges``); the C loop does the same."""
        self.plant.held = bool(self.k * self.dt < self.config.hold_s)

    @property
    def held(self) -> bool:
        """Whether the body is held now (EngineConfig.hold_s)."""
        return self.t < self.config.hold_s

    def _new_noise_block(self) -> None:
        """The next NOISE_BLOCK_STEPS steps' standard normals, for both loops."""
        ce = self._ce
        self._noise = self.sensor_rng.standard_normal(self._noise_per_step * NOISE_BLOCK_STEPS)
        ce.noise = ffi.from_buffer("double[]", self._noise)
        ce.noise_len, ce.noise_at = len(self._noise), 0

    def imu_reading(self) -> ImuReading:
        """The IMU's sample at the last grid point: what a MIP poll reports now."""
        r = ffi.unpack(self._grid.reading, 15)
        return ImuReading(r[0:3], r[3:6], r[6:9], r[9:12], r[12:15])

    def snapshot(self) -> dict[str, Any]:
        """The plant state and what drives it (for logs and the lockstep answers)."""
        p = self.config.params
        s = self.state.tolist()
        # beta(), plant.wheel_xy() in scalars (the same operations, the same numbers)
        return {
            "t": self.t,
            "state": s,
            "tau": [float(x) for x in self.tau],
            "u": [float(x) for x in self.u],
            "beta": [s[2], s[3] / p.n - s[2]],
            "omega": [s[6], s[7] / p.n - s[6]],
            "wheel_xy": list(self.plant.wheel_xy(s)),  # with the slid distance, if any
            "fallen": self.fallen,
            "lifted_off": bool(self.contact.lifted_off) if self.contact else False,
            "slipped": bool(self.contact.slipped) if self.contact else False,
        }


class ReferenceEngine(Engine):
    """The engine with its grid step in Python: the plant through Plant.advance, the servos'
    Mx64Servo.step, the IMU's ImuSensor.sample, one step at a time. Slower; the C stretch of
    Engine must give the same run (tests/sim_hw/test_sim_hw_batch.py)."""

    bus_model = "python"  # the C bus reads the C grid's servo laws
    loop_model = "python"  # the C loop runs the C grid

    def _init_grid(self) -> None:
        cfg = self.config
        self.sensor = ImuSensor(cfg.imu, self.sensor_rng, cfg.incline, cfg.params.g, self.dt)
        self._body: list[np.ndarray] = [self._body_position()]
        self._accel = np.zeros(3)
        zero = [0.0, 0.0, 0.0]
        self._reading = ImuReading(zero, zero, zero, zero, zero)  # as the C grid's, zeroed

    def _steps(self, n: int) -> None:
        for _ in range(n):
            self._step()

    def imu_reading(self) -> ImuReading:
        """The IMU's sample at the last grid point (the Python grid's)."""
        return self._reading

    def _restart_grid(self) -> None:
        self._body = [self._body_position()]
        self._accel = np.zeros(3)

    def _step(self) -> None:
        dt = self.dt
        beta, omega = self.beta()
        imp = self.config.servo
        if imp.battery_resistance_ohm > 0.0:  # both servos on one battery (drive_battery)
            v = drivetrain.battery_voltage(
                imp.battery_resistance_ohm, imp.standby_current_A,
                [s.current_A for s in self.servos],
            )  # fmt: skip
            for s in self.servos:
                s.voltage_V = v
        for i, s in enumerate(self.servos):
            self.tau[i] = s.step(Measured(float(beta[i]), float(omega[i])), dt)
        self.u = kinematics.u_from_motor_torques(self.config.params, self.tau)
        force = self._force()
        self._hold()
        if not self.fallen:
            try:
                self.contact = self.plant.advance(self.state, self.u, dt, f_body=force)
            except ArithmeticError:
                self.fallen = True
            if max(abs(self.state[0]), abs(self.state[1])) > self.config.fall_angle_rad:
                self.fallen = True
            if self.fallen:  # the body lies on the ground: it stops
                self.state[4:] = 0.0
                self.plant.stop_sliding()
        self.k += 1
        t = self.k * dt
        body = self._body_position()
        self._body.append(body)
        if len(self._body) > 3:
            self._body.pop(0)
        if len(self._body) == 3 and not self.fallen:  # central difference, 1 ms behind
            self._accel = (self._body[2] - 2.0 * self._body[1] + self._body[0]) / dt**2
        elif self.fallen:
            self._accel = np.zeros(3)
        reading = self._reading = self.sensor.sample(self.state, self._accel, dt)
        self.imu.tick(self.k, t, reading)


# -- the bus in C (sim_hw/csrc/dxl_bus.c): what the C takes and how it is handed over

_DXL_DONE, _DXL_OUTPUT, _DXL_FALLBACK, _DXL_FULL = (
    lib.DXL_DONE, lib.DXL_OUTPUT, lib.DXL_FALLBACK, lib.DXL_FULL
)  # fmt: skip
# the order of the grid's reading (sim_grid_t.reading: 5 x 3 numbers, as ImuReading's)
_READING_FIELDS = [f.name for f in dataclasses.fields(ImuReading)]
_ENG_DONE, _ENG_PYTHON, _ENG_FINISH, _ENG_NOISE, _ENG_ROOM, _ENG_EMIT = (
    lib.ENG_DONE, lib.ENG_PYTHON, lib.ENG_FINISH, lib.ENG_NOISE, lib.ENG_ROOM, lib.ENG_EMIT
)  # fmt: skip


def _dxl_table() -> Any:
    """The C bus's facts, filled from their one definition: the control table
    (omburo.protocol.mx64), the instruction codes and error bits (omburo.protocol.dynamixel),
    the register units (sim_hw/devices/motor.py)."""
    from . import motor

    tab = ffi.new("dxl_table_t *")
    tab.table_size, tab.eeprom_end = mx64.TABLE_SIZE, mx64.EEPROM_END
    assert mx64.TABLE_SIZE <= lib.DXL_TABLE_MAX
    for a in range(lib.DXL_TABLE_MAX):
        tab.owner[a] = -1
    for i, r in enumerate(mx64.CONTROL_TABLE):
        assert r.size in (1, 2)
        tab.reg_order[i] = r.address
        for a in range(r.address, r.address + r.size):
            tab.owner[a] = r.address
        tab.size[r.address], tab.rw[r.address] = r.size, int(r.access == "RW")
        tab.is_signed[r.address] = int(r.low is not None and r.low < 0)
        tab.has_range[r.address] = int(r.low is not None and r.high is not None)
        tab.low[r.address], tab.high[r.address] = r.low or 0, r.high or 0
    tab.n_regs = len(mx64.CONTROL_TABLE)
    for field_name, key in (
        ("a_id", "id"), ("a_baud", "baud_rate"), ("a_return_delay", "return_delay_time"),
        ("a_status_level", "status_return_level"), ("a_cw_limit", "cw_angle_limit"),
        ("a_ccw_limit", "ccw_angle_limit"), ("a_temperature_limit", "temperature_limit"),
        ("a_min_voltage", "min_voltage_limit"), ("a_max_voltage", "max_voltage_limit"),
        ("a_torque_enable", "torque_enable"), ("a_goal_position", "goal_position"),
        ("a_present_position", "present_position"), ("a_moving", "moving"), ("a_lock", "lock"),
        ("a_realtime_tick", "realtime_tick"), ("a_current", "current"),
        ("a_shutdown", "shutdown"), ("a_torque_control_mode", "torque_control_mode_enable"),
        ("a_goal_torque", "goal_torque"), ("a_moving_speed", "moving_speed"),
        ("a_torque_limit", "torque_limit"), ("a_p_gain", "p_gain"),
        ("a_goal_acceleration", "goal_acceleration"),
    ):  # fmt: skip
        setattr(tab, field_name, REG[key].address)
    # refresh packs Present Position .. Registered as one run (mx64._PRESENT)
    assert [REG[k].address - REG["present_position"].address for k in (
        "present_speed", "present_load", "present_voltage", "present_temperature", "registered"
    )] == [2, 4, 6, 7, 8]  # fmt: skip
    ins = dxl.Instruction
    tab.i_ping, tab.i_read, tab.i_write = ins.PING, ins.READ, ins.WRITE
    tab.i_reg_write, tab.i_action, tab.i_reset = ins.REG_WRITE, ins.ACTION, ins.FACTORY_RESET
    tab.i_sync_write, tab.i_bulk_read = ins.SYNC_WRITE, ins.BULK_READ
    tab.e_instruction, tab.e_range = int(E.INSTRUCTION), int(E.RANGE)
    tab.e_checksum, tab.e_angle_limit = int(E.CHECKSUM), int(E.ANGLE_LIMIT)
    tab.alarm_bits = ALARM_BITS
    tab.overheating, tab.input_voltage = int(E.OVERHEATING), int(E.INPUT_VOLTAGE)
    tab.broadcast, tab.gap_s = dxl.BROADCAST_ID, dxl.INTER_BYTE_TIMEOUT_S
    for v in range(256):
        tab.baud_bps[v] = mx64.baud_rate_bps(v)
    tab.zero_counts, tab.counts_per_rev = motor.ZERO_COUNTS, motor.COUNTS_PER_REV
    tab.speed_unit, tab.load_full_scale = motor.SPEED_UNIT_RAD_S, motor.LOAD_FULL_SCALE
    tab.current_offset, tab.current_unit = motor.CURRENT_OFFSET, motor.GOAL_TORQUE_UNIT_A
    tab.return_delay_unit = 2e-6  # Mx64Bus._status: Return Delay Time (5) in 2 us units
    tab.two_pi = 2.0 * math.pi
    tab.magnitude_mask, tab.cw_bit = mx64.MAGNITUDE_MASK, mx64.CW_BIT
    tab.position_kp = POSITION_KP_NM_PER_RAD
    tab.torque_limit_full_scale = motor.TORQUE_LIMIT_FULL_SCALE
    return tab


class _CBus:
    """The servos' bus in C over the Python bus's own C state (Mx64Bus.c: the servos'
    tables, Registered, flags, law keys and the counters are one memory), so the Python
    code around the grid (Mx64Servo.law, law_inputs) reads what the C writes. Holds the
    framer while it runs; ``to_python`` hands it back (a fault, a factory reset)."""

    def __init__(self, eng: Engine) -> None:
        self.tab = _dxl_table()
        (stall,) = {s.model.stall_torque for s in eng.servos}  # Present Load's full scale
        self.tab.stall_torque = stall
        (self.tab.k_t,) = {s.model.k_t for s in eng.servos}  # Goal Torque's current to torque
        bus = eng.bus
        self.c = c = bus.c  # the servos' tables and flags and the counters are already there
        self.eng = eng
        c.n = len(bus.framer.buf)
        ffi.memmove(c.buf, bytes(bus.framer.buf), c.n)
        c.last_t = bus.framer.last_t
        self._taken = ffi.new("int *")

    def to_python(self) -> None:
        """Hand the framer back to the Python bus (the C is not used again; the tables,
        flags and counters are the same memory)."""
        c, bus = self.c, self.eng.bus
        bus.framer.buf = bytearray(ffi.buffer(c.buf, c.n))
        bus.framer.last_t = c.last_t

    def take(self, hard: float, bound: float, check: bool) -> tuple[int, float]:
        """Host bytes of the bus link to the C (Link's queue, in order) while t < hard and
        t <= bound; returns (DXL_*, the bound lowered by output). A packet the C leaves to
        Python is handled here by the Python bus."""
        eng = self.eng
        link, c = eng.dxl_link, self.c
        lc = link.c
        while True:
            c.tx_free, c.link_baud, c.byte_time = lc.tx_free, lc.baud, lc.byte_time
            c.out_n = 0
            h = lc.rx.head
            rc = lib.dxl_bus_take(self.tab, c, lc.rx.t + h, lc.rx.b + h, lc.rx.tail - h,
                                  hard, bound, int(check),
                                  min(link.next_output_time(), eng.imu_link.next_output_time()),
                                  eng._grid, eng._laws, self._taken)  # fmt: skip
            taken = self._taken[0]
            lc.rx.head = h + taken
            n = c.out_n
            if n:
                link.make_out_room(n)
                lib.link_append(lc, c.out_t, c.out_b, n)
            lc.tx_free = c.tx_free
            if taken:
                eng.t = c.t
            bound = c.bound
            if rc == _DXL_FALLBACK:
                self._python_packet(bytes(ffi.buffer(c.fallback, c.fallback_at)), c.t)
                if check:
                    out = min(link.next_output_time(), eng.imu_link.next_output_time())
                    if out <= c.t:
                        return _DXL_OUTPUT, bound
                    bound = min(bound, out)
                if eng._cbus is None:
                    return _DXL_DONE, bound  # the Python bus from now on: the caller goes on
                continue
            if rc == _DXL_FULL:
                continue
            return rc, bound

    def _python_packet(self, packet: bytes, t: float) -> None:
        """A packet the C leaves to the reference: an ID or Baud Rate write (the link's baud
        follows), a factory reset (the C bus is then left for good), a value refresh cannot
        take."""
        eng = self.eng
        if packet[4] == dxl.Instruction.FACTORY_RESET:
            self.to_python()
            eng._cbus = None
            eng.bus.handle(packet, t, eng._measure)
            return
        eng.bus.handle(packet, t, eng._measure)

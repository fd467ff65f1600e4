"""Fault campaign: the firmware against faults of the simulated hardware, kind x rate.

Each cell is one firmware-in-the-loop run over ptys in lockstep (host/targets/fil.py), seeded, with
one fault switched on at ``FAULT_AT`` seconds through sim-hw (docs/sim-hw.md):

- ``byte_error``: corrupt bytes at a rate per byte on the Dynamixel bus, the IMU link or
  both (both directions of each);
- ``dropout``: the IMU stops streaming, or servo 1 stops answering, for a duration;
- ``servo_error``: servo 1 raises overload (0x20) or overheating (0x04) and holds it.

Each cell says whether the robot kept its balance, its worst tilt, whether the safety rules
(docs/safety.md) require torque off and whether and when it came, and the firmware's
error counters. Runs are independent and seeded, so they spread over the campaign
executors (host/campaigns/executor.py: process pool, Dask, serial) with the same results.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass
from typing import Any

from omburo.host.campaigns.executor import RunSeed
from omburo.host.firmware.facts import CONTROL_PERIOD_S

FAULT_AT = 2.0  # s: the robot has settled from its release by then
PERIOD = CONTROL_PERIOD_S
BYTE_RATES = (1e-5, 1e-4, 1e-3, 1e-2)
# docs/safety.md, rule 4's bound: no fault at this rate of corrupt bytes (per byte) or below
BYTE_RIDE_THROUGH_RATE = 1e-4


@dataclass(frozen=True)
class Thresholds:
    """Ride-through thresholds of dropouts, in seconds (docs/safety.md, "Dropouts: what is
    ridden through"), from the firmware build's limits.

    A dropout of d seconds loses floor(d / P) or ceil(d / P) of the 8 ms packets or bulk
    reads, depending on where it falls against them.

    IMU (rule 1): the core faults on its (limit + 1)-th step without a fresh sample; after
    the last good packet the watchdog runs those steps at the ticks from 12 ms on, so k lost
    packets give k - 1 or k of them (the tick's phase against the IMU's). At most ``limit``
    lost: ridden through; limit + 2 or more: torque off on any board; limit + 1: it depends
    on the tick's phase (in the simulation, where that phase is fixed: torque off).
    Servo (rule 3): ``miss_limit`` bulk reads in a row without its status is the fault.
    """

    imu_stale_limit: int  # the core's supervisor (gains.toml supervisor.imu_stale_periods)
    servo_miss_limit: int  # APP_SERVO_MISS_LIMIT (firmware/options.h)
    watchdog_s: float  # APP_WATCHDOG_US (firmware/options.h): 12 ms

    @property
    def imu_ride_through_s(self) -> float:
        return self.imu_stale_limit * PERIOD  # 24 ms; measured: every phase rides through

    @property
    def imu_torque_off_s(self) -> float:
        return (self.imu_stale_limit + 2) * PERIOD  # 40 ms; the simulation: from 32 ms

    @property
    def servo_ride_through_s(self) -> float:
        return (self.servo_miss_limit - 1) * PERIOD  # 16 ms

    @property
    def servo_torque_off_s(self) -> float:
        return self.servo_miss_limit * PERIOD  # 24 ms

    @property
    def imu_stale_bound_s(self) -> float:
        """Rule 1: the 12 ms watchdog, then limit + 1 periods."""
        return self.watchdog_s + (self.imu_stale_limit + 1) * PERIOD

    @property
    def servo_silent_bound_s(self) -> float:
        """Rule 3: miss_limit bulk reads, each with its 1.6 ms window (1 Mbps)."""
        return self.servo_miss_limit * PERIOD + 0.0016


@functools.cache
def thresholds() -> Thresholds:
    """The firmware build's thresholds (loads the cffi extension on first use)."""
    from omburo.host.firmware.app import app_config
    from omburo.host.firmware.loader import ffi, lib

    core = ffi.new("omb_core_t *")
    lib.omb_core_init(core)
    cfg = app_config()
    return Thresholds(
        int(core.cfg.imu_stale_limit), int(cfg.servo_miss_limit), cfg.watchdog_us * 1e-6
    )


# both sides of each boundary (Thresholds), and the phase-dependent band between
IMU_DROPOUTS_S = (0.01, 0.024, 0.028, 0.032, 0.04, 0.1, 1.0)
SERVO_DROPOUTS_S = (0.01, 0.016, 0.02, 0.024, 0.1, 1.0)
SERVO_ERROR_BOUND_S = 2 * PERIOD  # rule 2: the next bulk read


@dataclass(frozen=True)
class Cell:
    fault: str  # "byte_error" | "dropout" | "servo_error"
    link: str  # "dynamixel" | "imu" | "both"
    rate: float | None = None  # byte error rate (per byte)
    duration_s: float | None = None  # dropout length
    error: str | None = None  # "overload" | "overheat"

    def scenario_changes(self) -> dict[str, Any]:
        if self.fault == "byte_error":
            links = {"dynamixel": ("dxl",), "imu": ("imu",), "both": ("dxl", "imu")}[self.link]
            spec = f"corrupt={self.rate!r}"
            return {"byte_faults": tuple((f"{k}_{d}", spec) for k in links for d in ("rx", "tx"))}
        if self.fault == "dropout":
            assert self.duration_s is not None
            end = FAULT_AT + self.duration_s
            if self.link == "imu":
                faults = (f"imu_stop_streaming@{FAULT_AT}", f"imu_resume_streaming@{end}")
            else:
                faults = (f"servo_mute:1@{FAULT_AT}", f"servo_unmute:1@{end}")
            return {"device_faults": faults}
        return {"device_faults": (f"servo_{self.error}:1@{FAULT_AT}",)}

    @property
    def start_s(self) -> float:
        """When the fault begins: byte errors run from power-on, the others at FAULT_AT."""
        return 0.0 if self.fault == "byte_error" else FAULT_AT

    def label(self) -> str:
        if self.rate is not None:
            return f"{self.rate:g}"
        if self.duration_s is not None:
            return f"{self.duration_s:g} s"
        return str(self.error)

    def ride_through(self) -> bool | None:
        """Whether the rules require the robot to ride through this fault: True (it must
        keep balancing, torque on), False (torque off within torque_off_bound), None (a
        dropout whose outcome depends on its phase: either, but never a fall with the torque
        on). Byte errors: None too (rule 4 allows balance or a stale-data torque off)."""
        if self.fault == "servo_error":
            return False
        if self.fault == "dropout":
            assert self.duration_s is not None
            eps = 1e-9  # the thresholds are whole periods: a float a hair off is the same
            t = thresholds()
            ride, off = (
                (t.imu_ride_through_s, t.imu_torque_off_s)
                if self.link == "imu"
                else (t.servo_ride_through_s, t.servo_torque_off_s)
            )
            if self.duration_s <= ride + eps:
                return True
            if self.duration_s >= off - eps:
                return False
        return None

    def torque_off_bound(self) -> float | None:
        """Within how long after the fault began the torque must go off, if it goes off
        (None: it must not; byte errors: no bound, the reason is checked instead)."""
        if self.fault == "servo_error":
            return SERVO_ERROR_BOUND_S
        if self.fault == "dropout":
            if self.ride_through() is True:
                return None
            # the rule's bound plus the period in which the fault fell
            t = thresholds()
            bound = t.imu_stale_bound_s if self.link == "imu" else t.servo_silent_bound_s
            return bound + PERIOD
        return None


def default_cells() -> list[Cell]:
    cells = [Cell("byte_error", link, rate=r) for link in ("dynamixel", "imu", "both")
             for r in BYTE_RATES]  # fmt: skip
    cells += [Cell("dropout", "imu", duration_s=d) for d in IMU_DROPOUTS_S]
    cells += [Cell("dropout", "dynamixel", duration_s=d) for d in SERVO_DROPOUTS_S]
    cells += [Cell("servo_error", "dynamixel", error=e) for e in ("overload", "overheat")]
    return cells


@dataclass(frozen=True)
class CellSpec:
    cell: Cell
    seed: RunSeed
    duration_s: float
    target: str = "host"  # host (the host build over ptys) or simavr (the AVR ELF)


# The targets with simulated servos and IMU on serial links (sil has neither).
FAULT_TARGETS = ("host", "simavr")


def run_cell(spec: CellSpec) -> dict[str, Any]:
    """One cell: a firmware-in-the-loop run with its fault (top level: executors pickle it)."""
    from omburo.host.experiments.scenarios import station_keeping
    from omburo.host.targets import make_target

    sc = station_keeping().with_(
        name=f"faults-{spec.cell.fault}", duration_s=spec.duration_s, theta0_deg=(1.0, -1.0),
        **spec.cell.scenario_changes(),
    )  # fmt: skip
    seed = int(spec.seed.sequence().generate_state(1)[0])
    run = make_target(spec.target).run(sc, seed)
    m = run.metrics()
    fw = run.firmware
    assert fw is not None  # the campaign's targets run the whole firmware (host, simavr)
    off = fw.torque_off_s
    off_after = None if off is None else off - spec.cell.start_s
    bound = spec.cell.torque_off_bound()
    fault = fw.fault.name if fw.fault else "none"
    # a stale-data fault: the IMU or the encoders went stale, or a servo stopped answering;
    # a fall (core:fall_pitch, core:fall_roll) means the data were trusted too long
    stale = fault in ("servo_timeout", "core:imu_stale", "core:enc_stale")
    if spec.cell.fault == "byte_error":
        # rule 4: bad packets are skipped; up to its bound's rate balance is kept with no
        # fault; above it, balance is kept or the data went stale and the torque went off
        # for that reason (never a fall with the torque on)
        rode = not m["fell"] and off is None
        rate = spec.cell.rate if spec.cell.rate is not None else 0.0
        rule_met = rode or (rate > BYTE_RIDE_THROUGH_RATE and off is not None and stale)
    else:
        ride = spec.cell.ride_through()
        rode = not m["fell"] and off is None
        turned_off = off_after is not None and bound is not None and 0.0 <= off_after <= bound
        # True: must ride through; False: must turn off in time; None: either, no fall
        rule_met = rode if ride is True else turned_off if ride is False else rode or turned_off
    return {
        **asdict(spec.cell),
        "start_s": spec.cell.start_s,
        "seed": seed,
        "balanced": not m["fell"] and off is None,
        "max_tilt_deg": m["max_tilt_deg"],
        "torque_off_required": spec.cell.ride_through() is False,
        "ride_through_required": spec.cell.ride_through() is True,
        "torque_off_bound_s": bound,
        "torque_off_s": off_after,
        "rule_met": rule_met,
        "app_fault": fault,
        "app_fault_detail": fw.fault_detail,
        "counters": fw.counters,
    }


def _label(c: dict[str, Any]) -> str:
    return Cell(c["fault"], c["link"], c["rate"], c["duration_s"], c["error"]).label()


def summarize(cells: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "cells": cells,
        "all_rules_met": all(c["rule_met"] for c in cells),
        "fault_at_s": FAULT_AT,
    }


def table(result: dict[str, Any]) -> str:
    lines = [
        f"{'fault':12s} {'link':10s} {'rate / dur':>10s} {'balanced':>9s} {'tilt':>6s} "
        f"{'off after':>10s} {'rule':>5s}  firmware fault"
    ]
    for c in result["cells"]:
        what = _label(c)
        off = "-" if c["torque_off_s"] is None else f"{c['torque_off_s'] * 1e3:.0f} ms"
        lines.append(
            f"{c['fault']:12s} {c['link']:10s} {what:>10s} {c['balanced']!s:>9s} "
            f"{c['max_tilt_deg']:6.2f} {off:>10s} {'ok' if c['rule_met'] else 'NO':>5s}  "
            f"{c['app_fault']}"
        )
    lines.append(f"all rules met: {result['all_rules_met']}")
    return "\n".join(lines)


# The heat-map's panels: one per kind of fault, each with its own axis of what varies (a
# rate, a duration, a kind of servo error), in increasing order.
HEATMAP_PANELS = (
    ("byte_error", "corrupted bytes", "corruption rate (per byte)"),
    ("dropout", "dropouts", "dropout length (s)"),
    ("servo_error", "servo alarms", "alarm"),
)
OUTCOME_COLOURS = {"ok": "#c7e9c0", "off": "#fdd0a2", "rule": "#de2d26"}  # ColorBrewer


def _outcome(c: dict[str, Any]) -> tuple[str, str]:
    """A cell's colour key and text: balanced through it, torque off N ms after it began
    (the rules' safe reaction), and '!' where a safety rule was not met."""
    if c["balanced"]:
        key, text = "ok", "balanced"
    elif c["torque_off_s"] is not None:
        key, text = "off", f"off {c['torque_off_s'] * 1e3:.0f} ms"
    else:
        key, text = "off", "fell"
    if not c["rule_met"]:
        key, text = "rule", text + " !"
    return key, text


def heatmap(result: dict[str, Any], path) -> None:
    """A panel per kind of fault (corrupted bytes, dropouts, servo alarms), a row per link,
    a column per rate, duration or alarm in increasing order; the colour is what the firmware
    did (balanced through it, torque off: the safe reaction, or a safety rule not met)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Patch

    panels = []
    for fault, title, xlabel in HEATMAP_PANELS:
        cells = [c for c in result["cells"] if c["fault"] == fault]
        if not cells:
            continue
        links = list(dict.fromkeys(c["link"] for c in cells))
        # by rate or length (a stable sort: the alarms keep the campaign's order)
        ordered = sorted(cells, key=lambda c: c["rate"] or c["duration_s"] or 0.0)
        cols = list(dict.fromkeys(_label(c) for c in ordered))
        panels.append((title, xlabel, links, cols, cells))
    widths = [max(2, len(p[3])) for p in panels]
    fig, axes = plt.subplots(1, len(panels), figsize=(1.05 * sum(widths) + 2.5, 3.4),
                             gridspec_kw={"width_ratios": widths}, squeeze=False)  # fmt: skip
    blank = np.ones(3)
    for ax, (title, xlabel, links, cols, cells) in zip(axes[0], panels, strict=True):
        rgb = np.tile(blank, (len(links), len(cols), 1))
        for c in cells:
            i, j = links.index(c["link"]), cols.index(_label(c))
            key, text = _outcome(c)
            rgb[i, j] = to_rgb(OUTCOME_COLOURS[key])
            ax.text(j, i, text, ha="center", va="center", fontsize=8,
                    color="white" if key == "rule" else "black")  # fmt: skip
        for i in range(len(links)):
            for j in range(len(cols)):
                if (rgb[i, j] == blank).all():
                    ax.text(j, i, "not run", ha="center", va="center", fontsize=7, color="grey")
        ax.imshow(rgb, aspect="auto")
        ax.set_xticks(range(len(cols)), cols, rotation=30, ha="right")
        ax.set_yticks(range(len(links)), links)
        ax.set_xticks(np.arange(len(cols) + 1) - 0.5, minor=True)
        ax.set_yticks(np.arange(len(links) + 1) - 0.5, minor=True)
        ax.grid(which="minor", color="white", lw=2)
        ax.tick_params(which="minor", length=0)
        ax.set_xlabel(xlabel)
        ax.set_title(title, fontsize=10)
    handles = [Patch(color=OUTCOME_COLOURS["ok"], label="balanced through it"),
               Patch(color=OUTCOME_COLOURS["off"], label="torque off (the rules' reaction)"),
               Patch(color=OUTCOME_COLOURS["rule"], label="a safety rule not met (!)")]  # fmt: skip
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
    met = "every safety rule met" if result["all_rules_met"] else "a safety rule NOT met"
    fig.suptitle(
        f"Fault campaign ({result.get('target', 'host')} target). Byte errors from power-on, "
        f"the others at {FAULT_AT:g} s; off: torque off after the fault began; {met}.",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)

"""Firmware side by side: the paper's experiments on several ATmega2560 images in simavr,
each with its own robot file, the same simulated robot, seeds and scenarios
(``omburo compare``, docs/fidelity.md "The paper's controller").

A firmware that cannot take an experiment (no command port for a velocity reference) gets
the target's refusal in its cell, not a run. The one thing that may differ between them is
how long the robot is held upright before its release (``Scenario.hold_s``): as on the
bench, a firmware is held until it has booted. One that acts at once is not held (held at
3 degrees it drives its wheel against the hand and is thrown at the release), one that
boots for 0.26 s first is (released at t = 0 it is 5 and 6 degrees over by its first
command); the metrics start at each one's release.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from omburo.host.experiments.runner import paper_comparison, run_experiment
from omburo.host.experiments.scenarios import EXPERIMENTS
from omburo.host.targets import SimavrTarget
from omburo.host.targets.result import Run
from omburo.host.targets.robot import UnsupportedScenarioError

COMPARE_EXPERIMENTS = tuple(EXPERIMENTS)  # the paper's five
OURS = "omburo"  # this project's firmware (make firmware, robots/omburo.toml)


@dataclass(frozen=True)
class Firmware:
    """One image to compare: its label, the ELF (None: this project's, ``make firmware``)
    and its robot file (None: robots/omburo.toml)."""

    label: str
    elf: Path | None = None
    robot: Path | None = None
    hold_s: float = 0.0  # held upright until then (Scenario.hold_s)


def firmwares(
    elfs: Sequence[Path],
    robots: Sequence[Path],
    holds: Sequence[float] = (),
    ours: bool = True,
) -> list[Firmware]:
    """The firmware list of ``--elf A --robot A.toml --elf B ...``: ``robots`` pairs with
    ``elfs`` in order (none at all: each its default wiring); this project's first.
    ``holds``: one for all, or one per firmware in that order (this project's first).

    Raises
    ------
    ValueError
        A ``--robot`` count that is neither 0 nor the ``--elf`` count, a ``--hold-s`` count
        that is neither 0, 1 nor the firmware count, or two labels alike.
    """
    if robots and len(robots) != len(elfs):
        raise ValueError(f"--robot: one per --elf ({len(elfs)}), got {len(robots)}")
    out = [Firmware(OURS)] if ours else []
    for i, elf in enumerate(elfs):
        out.append(Firmware(Path(elf).stem, Path(elf), Path(robots[i]) if robots else None))
    if len(holds) not in (0, 1, len(out)):
        raise ValueError(f"--hold-s: one for all or one per firmware ({len(out)}, this "
                         f"project's first), got {len(holds)}")  # fmt: skip
    if holds:
        each = list(holds) * len(out) if len(holds) == 1 else list(holds)
        out = [replace(f, hold_s=float(h)) for f, h in zip(out, each, strict=True)]
    labels = [f.label for f in out]
    if len(set(labels)) != len(labels):
        raise ValueError(f"--elf: two images with the same name ({', '.join(labels)})")
    if not out:
        raise ValueError("--elf: nothing to compare (give an image, or keep this firmware)")
    return out


def compare(
    fws: Sequence[Firmware],
    experiments: Sequence[str] = COMPARE_EXPERIMENTS,
    seed: int = 0,
    profile: str = "realistic",
    duration: float | None = None,
    out: Path | None = None,
    progress: Callable[[str, str], None] | None = None,
    gdb: int | None = None,
) -> dict[str, Any]:
    """Each experiment on each firmware, in simavr.

    Parameters
    ----------
    fws : sequence of Firmware
        The images and their robot files.
    experiments : sequence of str
        Keys of ``EXPERIMENTS``.
    seed, profile, duration
        The same for every run (``run_experiment``'s); each firmware's own hold.
    out : Path, optional
        A folder for one figure per experiment (``compare-NAME.png``).
    progress : callable, optional
        Called with (experiment, firmware label) before each.
    gdb : int, optional
        simavr's gdb stub on this TCP port: each run's chip is held at reset until avr-gdb
        attaches and continues (docs/debugging.md), one session a run, in this order.

    Returns
    -------
    dict
        ``{"seed", "profile", "firmwares": [{label, elf, robot, hold_s}], "experiments":
        [{"experiment", "results": {label: run_experiment's result, or {"refused": why}},
        "rows": [(metric, {label: value}, paper)], "plot"}]}``.
    """
    result: dict[str, Any] = {
        "seed": seed,
        "profile": profile,
        "firmwares": [
            {"label": f.label, "elf": _text(f.elf), "robot": _text(f.robot), "hold_s": f.hold_s}
            for f in fws
        ],
        "experiments": [],
    }
    for name in experiments:
        if name not in EXPERIMENTS:
            raise ValueError(f"--experiments {name!r}: one of {', '.join(EXPERIMENTS)}")
        results: dict[str, dict[str, Any]] = {}
        runs: dict[str, list[Run]] = {}
        for f in fws:
            if progress is not None:
                progress(name, f.label)
            target = SimavrTarget(elf=f.elf, robot=f.robot, gdb=gdb)
            recorded: list[Run] = []
            try:
                r = run_experiment(name, target, seed, duration, profile=profile,
                                   hold_s=f.hold_s, recorded=recorded)  # fmt: skip
            except UnsupportedScenarioError as exc:
                results[f.label] = {"refused": str(exc)}
                continue
            results[f.label] = r
            runs[f.label] = recorded
        entry: dict[str, Any] = {"experiment": name, "results": results}
        entry["rows"] = _rows(name, results)
        if out is not None and runs:
            holds = {f.label: f.hold_s for f in fws}
            entry["plot"] = str(plot_compare(out / f"compare-{name}.png", name, runs, holds))
        result["experiments"].append(entry)
    return result


def _text(path: Path | None) -> str | None:
    return None if path is None else str(path)


def _rows(name: str, results: dict[str, dict[str, Any]]) -> list[tuple[str, dict[str, str], str]]:
    """(metric, {label: value}, paper) for the table, from ``paper_comparison``'s rows."""
    rows: dict[str, tuple[dict[str, str], str]] = {}
    order: list[str] = []
    for label, r in results.items():
        if "refused" in r:
            continue
        for metric, value, paper in paper_comparison(name, r):
            if metric not in rows:
                rows[metric] = ({}, paper)
                order.append(metric)
            rows[metric][0][label] = value
    for label, r in results.items():
        if "refused" in r:
            # UnsupportedScenarioError: "target .. cannot honour .. field 'f': REASON"; the
            # reason's first clause says it ("the robot file wires no telemetry_usart")
            why = r["refused"].split(": ", 1)[-1].split(":")[0]
            for metric in order or ["-"]:
                rows.setdefault(metric, ({}, ""))[0][label] = f"refused ({why})"
            order = order or ["-"]
    return [(m, rows[m][0], rows[m][1]) for m in order]


def table(result: dict[str, Any]) -> str:
    """The comparison as one Markdown table (a row per metric of each experiment)."""
    labels = [f["label"] for f in result["firmwares"]]
    held = ", ".join(f"{f['label']} {f['hold_s']:g} s" for f in result["firmwares"])
    lines = [
        f"profile {result['profile']}, seed {result['seed']}; held upright until: {held}",
        "",
        "| experiment | metric | " + " | ".join(labels) + " | paper |",
        "|---|---|" + "---|" * len(labels) + "---|",
    ]
    for e in result["experiments"]:
        for metric, values, paper in e["rows"]:
            cells = " | ".join(values.get(label, "") for label in labels)
            lines.append(f"| {e['experiment']} | {metric} | {cells} | {paper} |")
    return "\n".join(lines)


def plot_compare(
    path: Path, name: str, runs: dict[str, list[Run]], holds: dict[str, float]
) -> Path:
    """One figure of an experiment for every firmware: (a) each one's wheel trajectory,
    (b) each one's tilt from the vertical against time, its hold marked by a dotted line
    (several runs, as the incline's slopes: each drawn thin)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.8))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, rs) in enumerate(runs.items()):
        c = colours[i % len(colours)]
        for j, run in enumerate(rs):
            lw = 0.9 if len(rs) == 1 else 0.6
            tag = label if j == 0 else None
            ax.plot(run.xy[:, 0] * 100, run.xy[:, 1] * 100, lw=lw, color=c, label=tag)
            bx.plot(run.t, run.tilt_deg(), lw=lw, color=c, label=tag)
        if holds.get(label, 0.0) > 0.0:
            bx.axvline(holds[label], color=c, ls=":", lw=1.0, label=f"{label} released")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X (cm)")
    ax.set_ylabel("Y (cm)")
    ax.set_title("(a) wheel trajectory", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    bx.set_xlabel("time (s)")
    bx.set_ylabel("tilt from the vertical (deg)")
    bx.set_title("(b) tilt", fontsize=9)
    bx.grid(True, alpha=0.3)
    bx.legend(fontsize=8)
    top = max((float(np.max(r.tilt_deg())) for rs in runs.values() for r in rs), default=0.0)
    bx.set_ylim(0.0, min(max(top * 1.1, 1.0), 90.0))
    fig.suptitle(f"{name}: {', '.join(runs)} on the same simulated robot", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

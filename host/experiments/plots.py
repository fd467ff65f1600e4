"""Figures of runs (matplotlib, PNG), laid out like the paper's Figs. 5 to 9.

``plot_experiment`` draws one figure per experiment, with the experiment's own metric in its
title and the paper's value drawn where the paper gives one (the 4.5 cm circle of Fig. 5, the
3 s recovery of Fig. 6, eq. (13) for Fig. 9(d)); ``FIGURE_FILES`` names its file.
``plot_run`` is the one-run figure of a scenario of one's own and of Monte Carlo's worst runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt
import numpy as np

from omburo.host.experiments.scenarios import PAPER
from omburo.host.targets.metrics import CIRCLE_WINDOW_S, smallest_enclosing_circle
from omburo.host.targets.result import TILT_FELL_DEG, Run

# One file per experiment, by the paper's figure: what `run`, `run all`, `demo` and the
# report of `run all` use.
FIGURE_FILES: dict[str, str] = {
    "station-keeping": "fig5-station-keeping.png",
    "disturbance": "fig6-disturbance.png",
    "velocity-tracking": "fig7-velocity-tracking.png",
    "path-following": "fig8-path-following.png",
    "incline": "fig9-incline.png",
}


def circle_window_s(run: Run, window_s: float = CIRCLE_WINDOW_S) -> float:
    """The window the circle is judged over: the last ``window_s`` s, or the whole run."""
    return min(window_s, float(run.t[-1] - run.t[0]))


def caption(figure: str, what: str, where: str, result: str) -> str:
    """A figure's title as a paper's caption: ``Fig. 6. Disturbance rejection (host target).
    Recovery 3.35 s, 5.30 s; paper: within 3 s.``"""
    return f"{figure}. {what} ({where}). {result[:1].upper()}{result[1:]}."


def fell_at(run: Run) -> int | None:
    """The first sample at which the robot had fallen (tilt over ``TILT_FELL_DEG``, as
    ``Run.metrics`` judges ``fell``), or None."""
    over = np.flatnonzero(run.tilt_deg() > TILT_FELL_DEG)
    return int(over[0]) if over.size else None


def _legend_outside(ax: plt.Axes) -> None:
    """The legend right of the axes, where no trace runs."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def mark_hold(ax: plt.Axes, hold_s: float) -> None:
    """Shade a held start (``Scenario.hold_s``) on a time axis: held until the release."""
    if hold_s > 0.0:
        ax.axvspan(0.0, hold_s, color="0.85", alpha=0.6, lw=0, label=f"held until {hold_s:g} s")


def _release_point(ax: plt.Axes, run: Run) -> None:
    """Mark where the wheel was at the release of a held start (cm)."""
    hold = run.scenario.hold_s
    if hold > 0.0 and run.t[-1] >= hold:
        x, y = run.xy[int(np.searchsorted(run.t, hold))] * 100
        ax.plot([x], [y], "kx", ms=8, label=f"released at {hold:g} s")


def seen_pitch_roll(run: Run) -> tuple[np.ndarray, str]:
    """The body's pitch and roll as the firmware saw them (IMU, bias included), or, for a
    firmware that does not say (NaN: a foreign one, no telemetry), the true ones; and which."""
    if np.isnan(run.imu_pitch_roll).all():
        return run.attitude, "true"
    return run.imu_pitch_roll, "IMU"


def _angles(ax: plt.Axes, run: Run, pushes: bool = True) -> None:
    t = run.t
    mark_hold(ax, run.scenario.hold_s)
    angles, source = seen_pitch_roll(run)
    ax.plot(t, np.degrees(angles[:, 0]), lw=0.8, label=rf"pitch $\theta_1$ ({source})")
    ax.plot(t, np.degrees(angles[:, 1]), lw=0.8, label=rf"roll $\theta_2$ ({source})")
    if pushes:
        for k, push in enumerate(run.scenario.pushes):
            ax.axvline(push.t, color="grey", ls=":", lw=0.8, label="push" if k == 0 else None)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("body angle (deg)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    seen = "as the IMU reports them (bias included)" if source == "IMU" else (
        "true (the firmware reports no attitude)")  # fmt: skip
    ax.set_title(f"Body pitch and roll, {seen}", fontsize=9)


def _trajectory(ax: plt.Axes, run: Run, title: str) -> None:
    xy = run.xy * 100
    ax.plot(xy[:, 0], xy[:, 1], lw=0.8, color="tab:blue", label="wheel")
    ax.plot([xy[0, 0]], [xy[0, 1]], "k+", ms=10, label="start")
    _release_point(ax, run)
    sc = run.scenario
    if sc.reference_path is not None:
        ref = np.array([sc.reference_path(x) for x in run.t]) * 100
        ax.plot(ref[:, 0], ref[:, 1], "r--", lw=1.0, label="reference path")
    ax.set_xlabel("X (cm)")
    ax.set_ylabel("Y (cm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title(title, fontsize=9)


def _circle(ax: plt.Axes, run: Run, window_s: float) -> float:
    """Draw the smallest circle of the last window and the paper's 4.5 cm about the same
    centre; returns the diameter (m)."""
    last = run.t >= run.t[-1] - window_s
    cx, cy, r = smallest_enclosing_circle([tuple(p) for p in run.xy[last]])
    ours = plt.Circle((cx * 100, cy * 100), r * 100, fill=False, ls="--", color="tab:red")
    ours.set_label(f"smallest circle, last {round(window_s, 1):g} s: {2 * r * 100:.2f} cm")
    ax.add_patch(ours)
    paper_r = PAPER["circle_diameter_m"] / 2 * 100
    theirs = plt.Circle((cx * 100, cy * 100), paper_r, fill=False, ls=":", color="grey")
    theirs.set_label(f"paper: about {2 * paper_r:.1f} cm")
    ax.add_patch(theirs)
    reach = float(np.max(np.abs(run.xy - (cx, cy)))) * 100  # the whole trajectory in view
    pad = max(paper_r, r * 100, reach) * 1.1
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(cx * 100 - pad, cx * 100 + pad)
    ax.set_ylim(cy * 100 - pad, cy * 100 + pad)
    return 2 * r


def plot_station_keeping(path: Path, runs: Sequence[Run], where: str) -> Path:
    run = runs[0]
    window = circle_window_s(run)
    fig, (ax_xy, ax_th) = plt.subplots(1, 2, figsize=(12, 5))
    _trajectory(ax_xy, run, "(a) Wheel trajectory on the floor")
    d = _circle(ax_xy, run, window)
    ax_xy.legend(loc="upper right", fontsize=8)
    _angles(ax_th, run)
    ax_th.set_title("(b) " + ax_th.get_title(), fontsize=9)
    result = (f"circle {d * 100:.2f} cm over the last {round(window, 1):g} s; paper: about "
              f"{PAPER['circle_diameter_m'] * 100:.1f} cm")  # fmt: skip
    fig.suptitle(caption("Fig. 5", "Station keeping", where, result), fontsize=11)
    return _save(fig, path)


def plot_disturbance(path: Path, runs: Sequence[Run], where: str) -> Path:
    run = runs[0]
    rec = run.recovery_times()
    limit = PAPER["recovery_time_s"]
    fig, (ax_th, ax_p) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    _angles(ax_th, run)
    ax_th.set_xlabel("")  # the time axis is shared with the panel below
    for push, r in zip(run.scenario.pushes, rec, strict=True):
        ax_th.axvspan(push.t, push.t + limit, color="tab:green", alpha=0.12)
        if r is not None:
            ax_th.axvline(push.t + r, color="tab:green", lw=1.0)
    ax_th.plot(
        [], [], color="tab:green", alpha=0.3, lw=6, label=f"paper: recovered within {limit:g} s"
    )
    ax_th.plot([], [], color="tab:green", lw=1.0, label="recovered here")
    _legend_outside(ax_th)
    ax_th.set_title("(a) " + ax_th.get_title(), fontsize=9)
    mark_hold(ax_p, run.scenario.hold_s)
    ax_p.plot(run.t, run.xy[:, 0] * 100, lw=0.8, label="X")
    ax_p.plot(run.t, run.xy[:, 1] * 100, lw=0.8, label="Y")
    for push in run.scenario.pushes:
        ax_p.axvline(push.t, color="grey", ls=":", lw=0.8)
    ax_p.set_xlabel("time (s)")
    ax_p.set_ylabel("wheel position (cm)")
    ax_p.grid(True, alpha=0.3)
    _legend_outside(ax_p)
    ax_p.set_title("(b) Wheel position", fontsize=9)
    words = ", ".join("never" if r is None else f"{r:.2f} s" for r in rec)
    result = f"recovery after the pushes {words}; paper: within {limit:g} s"
    fig.suptitle(caption("Fig. 6", "Disturbance rejection", where, result), fontsize=11)
    return _save(fig, path)


def plot_velocity_tracking(path: Path, runs: Sequence[Run], where: str) -> Path:
    run = runs[0]
    fig, (ax_v, ax_th) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    v = run.velocity()
    ax_v.plot(run.t, v[:, 0], lw=0.8, color="tab:blue", label=r"$v_x$ wheel")
    ax_v.plot(run.t, v[:, 1], lw=0.8, color="tab:orange", label=r"$v_y$ wheel")
    ax_v.plot(run.t, run.v_cmd[:, 0], "k--", lw=0.8, label=r"$v_x$ command")
    ax_v.plot(run.t, run.v_cmd[:, 1], "k:", lw=0.8, label=r"$v_y$ command")
    ax_v.set_ylabel("velocity (m/s)")
    ax_v.grid(True, alpha=0.3)
    ax_v.legend(loc="upper right", fontsize=8)
    ax_v.set_title("(a) Wheel velocity and its command", fontsize=9)
    _angles(ax_th, run, pushes=False)
    ax_th.set_title("(b) " + ax_th.get_title(), fontsize=9)
    err = run.velocity_rms_error()
    words = "no plateau" if math.isnan(err) else f"RMS error {err:.3f} m/s on the plateaus"
    fig.suptitle(caption("Fig. 7", "Velocity tracking", where, words), fontsize=11)
    return _save(fig, path)


def plot_path_following(path: Path, runs: Sequence[Run], where: str) -> Path:
    fig, axes = plt.subplots(1, len(runs), figsize=(6 * len(runs), 5.5), squeeze=False)
    errs = []
    for k, (ax, run) in enumerate(zip(axes[0], runs, strict=True)):
        e = run.path_rms_error()
        shape = run.scenario.name.removeprefix("path-")
        fell = fell_at(run)
        note = "" if fell is None else f", fell at {run.t[fell]:.1f} s"
        errs.append(f"{shape} {e * 100:.1f} cm{note}")
        _trajectory(ax, run, f"({chr(ord('a') + k)}) {shape.capitalize()}: RMS error "
                             f"{e * 100:.1f} cm{note}")  # fmt: skip
        if fell is not None:
            x, y = run.xy[fell] * 100
            ax.plot([x], [y], "X", color="tab:red", ms=11, label=f"fell ({run.t[fell]:.1f} s)")
        ax.legend(loc="best", fontsize=8)
    result = "RMS distance to the reference: " + "; ".join(errs)
    fig.suptitle(caption("Fig. 8", "Path following", where, result), fontsize=11)
    return _save(fig, path)


def plot_incline(path: Path, runs: Sequence[Run], where: str, metrics: Sequence[dict]) -> Path:
    from omburo.sim_hw.plant.incline import eq13_lean
    from omburo.sim_hw.plant.params import PAPER as PARAMS

    fig, (ax_l, ax_th) = plt.subplots(1, 2, figsize=(12, 5))
    gam = np.array([m["gamma_deg"] for m in metrics])
    lean = np.array([m["lean_deg"] for m in metrics])
    held = np.array([m["held"] for m in metrics], dtype=bool)
    g = np.linspace(0, max(PAPER["max_incline_deg"], float(gam.max())), 100)
    ax_l.plot(
        g,
        [math.degrees(eq13_lean(PARAMS, math.radians(x))) for x in g],
        "k-",
        lw=1.0,
        label="eq. (13)",
    )
    ax_l.plot(gam[held], lean[held], "o", color="tab:blue", label="this run (held)")
    if (~held).any():
        ax_l.plot(gam[~held], lean[~held], "x", color="tab:red", label="this run (not held)")
    ax_l.set_xlabel(r"slope $\gamma$ (deg)")
    ax_l.set_ylabel("uphill lean of the centre of mass from vertical (deg)")
    ax_l.grid(True, alpha=0.3)
    ax_l.legend(loc="upper left", fontsize=8)
    ax_l.set_title("(d) Steady lean against the slope", fontsize=9)
    for run, m in zip(runs, metrics, strict=True):
        angles, source = seen_pitch_roll(run)
        ax_th.plot(run.t, np.degrees(angles[:, 0]), lw=0.8, label=f"{m['gamma_deg']:g} deg")
    mark_hold(ax_th, runs[0].scenario.hold_s)
    ax_th.set_xlabel("time (s)")
    ax_th.set_ylabel(f"body pitch, {source} (deg)")
    ax_th.grid(True, alpha=0.3)
    ax_th.legend(loc="best", fontsize=7, title="slope", title_fontsize=7)
    ax_th.set_title("Body pitch on each slope", fontsize=9)
    # eq. (13) is a standing robot's lean: a slope it fell on has none (as the terminal says)
    standing = [abs(m["lean_deg"] - m["lean_eq13_deg"]) for m in metrics if not m["fell"]]
    top = max(gam[held]) if held.any() else 0.0
    lean = (f"lean within {max(standing):.2f} deg of eq. (13) where it stood" if standing
            else "fell on every slope")  # fmt: skip
    result = f"held up to {top:g} deg (paper: about {PAPER['max_incline_deg']:g} deg), {lean}"
    fig.suptitle(caption("Fig. 9", "Incline", where, result), fontsize=11)
    return _save(fig, path)


def plot_experiment(
    path: Path, name: str, runs: Sequence[Run], where: str, metrics: Sequence[dict[str, Any]]
) -> Path:
    """The figure of one of the paper's experiments, in the paper's layout.

    Parameters
    ----------
    path : Path
        The PNG to write (its folder is created).
    name : str
        A key of ``FIGURE_FILES``; anything else gets ``plot_run``'s figure of its first run.
    runs : sequence of Run
        The experiment's runs, in its scenarios' order.
    where : str
        What ran it, for the title (e.g. ``"host target"``).
    metrics : sequence of dict
        Each run's metrics (``Run.metrics`` plus the incline's ``lean_deg``).

    Returns
    -------
    Path
        ``path``.
    """
    if name == "station-keeping":
        return plot_station_keeping(path, runs, where)
    if name == "disturbance":
        return plot_disturbance(path, runs, where)
    if name == "velocity-tracking":
        return plot_velocity_tracking(path, runs, where)
    if name == "path-following":
        return plot_path_following(path, runs, where)
    if name == "incline":
        return plot_incline(path, runs, where, metrics)
    return plot_run(path, f"{runs[0].scenario.name}, {where}", runs[0])


def plot_run(
    path: Path,
    title: str,
    run: Run,
    metrics: dict[str, Any] | None = None,
    circle_window_s: float = CIRCLE_WINDOW_S,
) -> Path:
    """One run: the wheel's trajectory (with the smallest circle of the last window, or the
    reference path), the body's angles, and the velocity against its command when there is
    one. The title is ``title`` and, in words, the metric that belongs to the run.

    ``metrics`` is accepted for callers that pass it and not drawn (the title says the
    run's own metric).
    """
    del metrics
    sc = run.scenario
    has_v = sc.velocity is not None
    ncols = 3 if has_v else 2
    fig, axes = plt.subplots(1, ncols, figsize=(6 * ncols, 5))
    _trajectory(axes[0], run, "wheel trajectory on the floor")
    words = ""
    if sc.reference_path is not None:
        words = f"path RMS error {run.path_rms_error() * 100:.1f} cm"
    elif not has_v:
        window = min(circle_window_s, float(run.t[-1] - run.t[0]))
        if window > 0:
            d = _circle(axes[0], run, window)
            # the window as the legend gives it: a 3 s run spans 2.992 s of 8 ms samples
            words = f"circle {d * 100:.1f} cm over the last {round(window, 1):g} s"
    axes[0].legend(loc="upper right", fontsize=8)
    _angles(axes[1], run)
    if has_v:
        ax_v = axes[2]
        v = run.velocity()
        ax_v.plot(run.t, v[:, 0], lw=0.8, color="tab:blue", label=r"$v_x$ wheel")
        ax_v.plot(run.t, v[:, 1], lw=0.8, color="tab:orange", label=r"$v_y$ wheel")
        ax_v.plot(run.t, run.v_cmd[:, 0], "k--", lw=0.8, label=r"$v_x$ command")
        ax_v.plot(run.t, run.v_cmd[:, 1], "k:", lw=0.8, label=r"$v_y$ command")
        ax_v.set_xlabel("time (s)")
        ax_v.set_ylabel("velocity (m/s)")
        ax_v.grid(True, alpha=0.3)
        ax_v.legend(loc="best", fontsize=8)
        ax_v.set_title("wheel velocity against the command", fontsize=9)
        if sc.reference_path is None:
            err = run.velocity_rms_error()
            if not math.isnan(err):
                words = f"velocity RMS error {err:.3f} m/s on the plateaus"
    tilt = float(np.max(run.tilt_deg()))
    state = "fell" if tilt > TILT_FELL_DEG else f"largest tilt {tilt:.1f} deg"
    fig.suptitle(f"{title}: {', '.join(filter(None, [words, state]))}", fontsize=11)
    return _save(fig, path)

"""Figures of runs (matplotlib, PNG), drawn like the paper's Fig. 5-8."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt
import numpy as np

from .metrics import smallest_enclosing_circle


def plot_run(
    path: Path,
    title: str,
    t: np.ndarray,
    state: np.ndarray,
    xy: np.ndarray,
    v_cmd: np.ndarray | None = None,
    circle_window_s: float = 10.0,
    metrics: dict[str, Any] | None = None,
) -> Path:
    """Wheel trajectory (with the smallest circle over the last window) and body angles."""
    fig, (ax_xy, ax_th) = plt.subplots(
        1, 2, figsize=(12, 5), gridspec_kw={"width_ratios": [1, 1.4]}
    )
    ax_xy.plot(xy[:, 0] * 100, xy[:, 1] * 100, lw=0.8, color="tab:blue", label="wheel")
    ax_xy.plot([0], [0], "k+", ms=10, label="start")
    last = t >= t[-1] - circle_window_s
    if np.count_nonzero(last) > 1:
        cx, cy, r = smallest_enclosing_circle([tuple(p) for p in xy[last]])
        circle = plt.Circle(
            (cx * 100, cy * 100), r * 100, fill=False, ls="--", color="tab:red",
            label=f"last {circle_window_s:g} s: {2 * r * 100:.1f} cm",
        )  # fmt: skip
        ax_xy.add_patch(circle)
    ax_xy.set_xlabel("X (cm)")
    ax_xy.set_ylabel("Y (cm)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.grid(True, alpha=0.3)
    ax_xy.legend(loc="best", fontsize=8)
    ax_xy.set_title("wheel trajectory")
    ax_th.plot(t, np.degrees(state[:, 0]), lw=0.8, label=r"$\theta_1$ pitch")
    ax_th.plot(t, np.degrees(state[:, 1]), lw=0.8, label=r"$\theta_2$ roll")
    ax_th.set_xlabel("t (s)")
    ax_th.set_ylabel("body angle (deg)")
    ax_th.grid(True, alpha=0.3)
    if v_cmd is not None and np.any(v_cmd):
        ax_v = ax_th.twinx()
        ax_v.plot(t, v_cmd[:, 0], "k:", lw=0.8, label="v_cmd x")
        ax_v.plot(t, v_cmd[:, 1], "k--", lw=0.6, label="v_cmd y")
        ax_v.set_ylabel("commanded velocity (m/s)")
        ax_v.legend(loc="lower right", fontsize=8)
    ax_th.legend(loc="upper right", fontsize=8)
    ax_th.set_title("body orientation (model angles, without the IMU bias)")
    subtitle = ""
    if metrics:
        keys = ("circle_diameter_m", "max_tilt_deg", "fell")
        subtitle = "  ".join(
            f"{k}={metrics[k]:.4g}" if isinstance(metrics[k], float) else f"{k}={metrics[k]}"
            for k in keys
            if k in metrics
        )
    fig.suptitle(f"{title}\n{subtitle}", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

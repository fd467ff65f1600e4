"""An animation of a run (``omburo run --animate FILE.gif|.mp4``): the robot from the side
and from the front, the wheel's trace on the floor, the time.

Drawn from the run's log (``Run``): the body's true pitch and roll from the vertical, the
wheel's angle psi1 = theta1 + phi1 and the contact roller's angle psi2 = theta2 + phi2 (the
rolling conditions x = R psi1, y = r psi2 of Appendix A, sim_hw/plant/dynamics.py ``wheel_xy``), and
the wheel's position. Lengths are Table II's (sim_hw/plant/params.py); the body is drawn as a bar
to twice the height l of its centre of mass. GIFs are written with Pillow (matplotlib's
dependency); MP4 needs ffmpeg on the PATH (Debian's ``ffmpeg``), or the option is refused.

Matplotlib draws the static parts once (axes, ticks, floor) and each frame only the moving
artists over that background (blitting): about 100 times faster than a full redraw per
frame (``matplotlib.animation``'s writers), which made a 30 s run take minutes.
"""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from omburo.host.targets.result import Run
from omburo.sim_hw.plant.params import PAPER as PARAMS

FPS = 25  # frames per second of the file (the run is 125 Hz: every 5th period)


def frame_indices(n_samples: int, period_s: float, fps: float = FPS) -> np.ndarray:
    """The log rows drawn: one per 1/fps s of robot time (the first row always)."""
    stride = max(1, round(1.0 / (fps * period_s)))
    return np.arange(0, n_samples, stride)


def check_path(path: Path) -> None:
    """Refuse a file the writers cannot make (before a run starts): ValueError naming it."""
    suffix = path.suffix.lower()
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError("--animate: .mp4 needs ffmpeg (apt-get install ffmpeg); .gif works")
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"--animate: a .gif or .mp4 file, got {path.name!r}")


def animate_run(path: Path, run: Run, fps: float = FPS, dpi: int = 72) -> Path:
    """Write the animation of ``run`` to ``path`` (.gif or .mp4).

    Parameters
    ----------
    path : Path
        The file; its suffix chooses the writer (Pillow for GIF, ffmpeg for MP4).
    run : Run
        What a target recorded.
    fps : float
        Frames per second of robot time (and of the file: it plays in real time).
    dpi : int
        Resolution.

    Returns
    -------
    Path
        ``path``, its folder created.

    Raises
    ------
    ValueError
        A suffix other than .gif or .mp4, or .mp4 without ffmpeg.
    """
    check_path(path)
    R, r, l = PARAMS.R, PARAMS.r, PARAMS.l
    t = run.t
    period = float(t[1] - t[0]) if len(t) > 1 else 1.0 / 125
    idx = frame_indices(len(t), period, fps)
    pitch, roll = run.attitude[:, 0], run.attitude[:, 1]
    psi1 = run.state[:, 0] + run.state[:, 2]  # wheel angle: x = R psi1
    psi2 = run.state[:, 1] + run.state[:, 3]  # contact roller angle: y = r psi2
    x, y = run.xy[:, 0], run.xy[:, 1]

    fig, (ax_s, ax_f, ax_top) = plt.subplots(1, 3, figsize=(11, 3.8), dpi=dpi)
    height = R + 2 * l + 0.05
    views = ((ax_s, "side (X-Z)", "X (m)", x), (ax_f, "front (Y-Z)", "Y (m)", y))
    for ax, title, label, along in views:
        # fixed limits (the whole run's range): the background is drawn once
        lo = min(float(along.min()), -0.0) - height / 2
        hi = max(float(along.max()), 0.0) + height / 2
        ax.set_xlim(lo, hi)
        ax.set_ylim(-0.02, height)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(label)
        ax.set_ylabel("Z (m)")
        ax.set_title(title, fontsize=9)
        ax.axhline(0.0, color="k", lw=1.0)
    half = max(float(np.ptp(x)), float(np.ptp(y)), 0.1) / 2 * 1.15
    mid_x, mid_y = (float(x.min()) + float(x.max())) / 2, (float(y.min()) + float(y.max())) / 2
    ax_top.set_aspect("equal", adjustable="box")
    ax_top.set_xlim(mid_x - half, mid_x + half)
    ax_top.set_ylim(mid_y - half, mid_y + half)
    ax_top.set_xlabel("X (m)")
    ax_top.set_ylabel("Y (m)")
    ax_top.set_title("wheel trace on the floor (top)", fontsize=9)
    ax_top.grid(True, alpha=0.3)

    ring = np.linspace(0, 2 * math.pi, 40)
    moving = [
        ax_s.plot([], [], color="tab:blue", lw=1.5)[0],  # side: wheel
        ax_s.plot([], [], color="tab:blue", lw=0.8)[0],  # side: spokes
        ax_s.plot([], [], color="tab:orange", lw=4)[0],  # side: body
        ax_f.plot([], [], color="tab:blue", lw=1.5)[0],  # front: wheel, edge-on
        ax_f.plot([], [], color="tab:green", lw=1.2)[0],  # front: contact roller
        ax_f.plot([], [], color="tab:orange", lw=4)[0],  # front: body
        ax_top.plot([], [], color="tab:blue", lw=0.8)[0],  # trace
        ax_top.plot([], [], "o", color="tab:red", ms=4)[0],  # where the wheel is
        fig.text(0.5, 0.97, "", ha="center", va="top", fontsize=11),  # the time
    ]
    s_wheel, s_spokes, s_body, f_wheel, f_roller, f_body, trace, dot, clock = moving
    for a in moving:
        a.set_animated(True)  # left out of the background

    def draw(k: int) -> None:
        # side: wheel of radius R rolling along X, spokes turned by psi1, body tilted by pitch
        cx = x[k]
        s_wheel.set_data(cx + R * np.cos(ring), R + R * np.sin(ring))
        a = -psi1[k] + np.array([0, math.pi, math.nan, math.pi / 2, 3 * math.pi / 2])
        s_spokes.set_data(cx + R * np.cos(a), R + R * np.sin(a))
        s_body.set_data([cx, cx + 2 * l * math.sin(pitch[k])], [R, R + 2 * l * math.cos(pitch[k])])
        # front: the wheel edge-on (a bar of height 2R tilted by roll), the contact roller
        # of radius r turned by psi2, the body tilted by roll
        cy = y[k]
        sr, cr = math.sin(roll[k]), math.cos(roll[k])
        f_wheel.set_data([cy, cy + 2 * R * sr], [0.0, 2 * R * cr])
        b = psi2[k] + np.array([0.0, math.pi])
        f_roller.set_data(
            np.concatenate([cy + r * np.cos(ring), [math.nan], cy + r * np.cos(b)]),
            np.concatenate([r + r * np.sin(ring), [math.nan], r + r * np.sin(b)]),
        )
        f_body.set_data([cy + R * sr, cy + (R + 2 * l) * sr], [R * cr, (R + 2 * l) * cr])
        trace.set_data(x[: k + 1], y[: k + 1])
        dot.set_data([x[k]], [y[k]])
        clock.set_text(
            f"{run.scenario.name}   t = {t[k]:5.2f} s   pitch {math.degrees(pitch[k]):+5.1f} deg"
            f"   roll {math.degrees(roll[k]):+5.1f} deg"
        )

    fig.tight_layout(rect=(0, 0, 1, 0.93))
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = _Frames(path, fps, canvas.get_width_height())
    try:
        for k in idx:
            draw(int(k))
            canvas.restore_region(background)
            for a in moving:
                fig.draw_artist(a)
            frames.add(np.asarray(canvas.buffer_rgba())[..., :3])
    finally:
        plt.close(fig)
    frames.close()
    return path


class _Frames:
    """RGB frames into a GIF (Pillow, a 64-colour palette per frame) or an MP4 (ffmpeg)."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]) -> None:
        self.path, self.fps, self.images = path, fps, []
        self.proc = None
        if path.suffix.lower() == ".mp4":
            w, h = size
            self.proc = subprocess.Popen(
                ["ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                 "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-", "-vf",
                 "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", str(path)],
                stdin=subprocess.PIPE,
            )  # fmt: skip

    def add(self, rgb: np.ndarray) -> None:
        if self.proc is not None:
            assert self.proc.stdin is not None
            self.proc.stdin.write(np.ascontiguousarray(rgb).tobytes())
        else:
            from PIL import Image

            self.images.append(Image.fromarray(rgb).quantize(colors=64))

    def close(self) -> None:
        if self.proc is not None:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            if self.proc.wait() != 0:
                raise RuntimeError(f"ffmpeg failed writing {self.path}")
            return
        first, *rest = self.images
        first.save(self.path, save_all=True, append_images=rest,
                   duration=round(1000 / self.fps), loop=0)  # fmt: skip

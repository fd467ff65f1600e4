"""What a new user meets in the first hour (issue 28): the run's header names the simulated
robot, a criterion not judged says so and why, ``omburo sil`` is ``omburo run --target sil``
with an exit status that reflects the criteria, ``--plot`` takes a figure file, the other
commands use the same option names and units.

The runs here are on the sil target (the fastest: a 20 s run takes about 0.2 s of CPU).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from omburo.host.cli import main

pytestmark = pytest.mark.ffi


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_the_header_names_the_robot_and_says_sil_has_only_the_ideal_one(capsys) -> None:
    code, out, _ = _run(capsys, "run", "custom", "--target", "sil", "--duration", "1")
    assert code == 0
    header = out.splitlines()[0]
    assert "ideal robot" in header and "sil has no device models" in header, header


def test_a_circle_not_judged_says_so_and_why(capsys) -> None:
    """The circle criterion needs a settled run (runner.CIRCLE_JUDGED_FROM_S): under it the
    circle is printed, marked not judged, never silently skipped."""
    from omburo.host.experiments.runner import CIRCLE_JUDGED_FROM_S

    code, out, _ = _run(capsys, "sil", "station-keeping", "--duration", "10")
    circle = next(line for line in out.splitlines() if "circle" in line)
    assert f"not judged (< {CIRCLE_JUDGED_FROM_S:g} s)" in circle, out
    assert code == 0
    code, out, _ = _run(capsys, "sil", "station-keeping", "--duration", "20")
    assert "not judged" not in out


def test_sil_without_pi_drifts_and_exits_1(capsys) -> None:
    """Section IV-B: the biased robot without PI leaves (about 50 cm over the last 10 s of
    20 s, against the 4.5 cm criterion; with PI 0.35 cm): `omburo sil --no-pi` says the
    criterion failed and exits 1, as `omburo run --target sil --no-pi` does."""
    for argv in (("sil", "station-keeping"), ("run", "station-keeping", "--target", "sil")):
        code, out, _ = _run(capsys, *argv, "--duration", "20", "--no-pi", "--json")
        r = json.loads(out)
        circle = next(c for c in r["criteria"] if c["name"] == "circle_diameter_m")
        assert code == 1 and not circle["held"] and circle["value"] > 0.2, circle
    code, out, _ = _run(capsys, "sil", "station-keeping", "--duration", "20", "--json")
    assert code == 0 and json.loads(out)["passed"]


def test_sil_takes_runs_names_only(capsys) -> None:
    assert main(["sil", "station-keeping", "--target", "host", "--duration", "1"]) == 2
    assert "choose from 'sil'" in capsys.readouterr().err
    assert main(["sil", "velocity-step"]) == 2  # sil's old name: run's is velocity-tracking
    assert "velocity-tracking" in capsys.readouterr().err


def test_run_all_with_one_log_file_writes_one_per_experiment(capsys, tmp_path: Path) -> None:
    """`run all --log run.csv` once overwrote run.csv with each experiment in turn: each
    experiment now has its own file, run-NAME.csv (run-NAME-RUN.csv for several runs), and
    the JSON names them all, none twice."""
    from omburo.host.experiments.scenarios import EXPERIMENTS

    log = tmp_path / "run.csv"
    argv = ("run", "all", "--target", "sil", "--duration", "1", "--log", str(log))
    code, out, _ = _run(capsys, *argv, "--out", str(tmp_path / "out"), "--json")
    assert code in (0, 1), out  # 1 s is too short for some criteria: the files matter here
    named = []
    for r in json.loads(out)["experiments"]:
        named += [r["log"]] if "log" in r else [run["log"] for run in r["runs"]]
    assert len(named) == len(set(named)), f"one log file written twice: {named}"
    assert not log.exists(), "the bare --log file was written: one experiment over another"
    for name in EXPERIMENTS:
        mine = [p for p in named if Path(p).name.startswith(f"run-{name}")]
        assert mine and all(Path(p).is_file() for p in mine), (name, named)


@pytest.mark.parametrize("suffix", [".png", ".pdf", ".svg"])
def test_plot_takes_a_figure_file(capsys, tmp_path: Path, suffix: str) -> None:
    fig = tmp_path / "out" / f"fig{suffix}"
    code, out, _ = _run(capsys, "sil", "custom", "--duration", "1", "--plot", str(fig))
    assert code == 0 and fig.is_file() and fig.stat().st_size > 1000, out
    head = fig.read_bytes()[:5]
    assert head == {".png": b"\x89PNG\r", ".pdf": b"%PDF-", ".svg": b"<?xml"}[suffix]


def test_plot_refuses_a_suffix_it_cannot_write(capsys, tmp_path: Path) -> None:
    code = main(["sil", "custom", "--plot", str(tmp_path / "fig.jpg")])
    err = capsys.readouterr().err
    assert code == 2 and "--plot" in err and ".jpg" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "fig.jpg").exists()


def test_montecarlo_takes_the_com_offset_in_mm_as_run_does(capsys) -> None:
    from omburo.host.cli import build_parser
    from omburo.host.cli.montecarlo import _spread

    args = build_parser().parse_args(["montecarlo", "--com-offset-mm", "4"])
    spread = _spread(args)
    assert spread.com_offset_m == pytest.approx(0.004)
    assert spread.options() == ["--com-offset-mm", "4"]  # the replay line names it alike
    assert main(["montecarlo", "--com-offset-m", "0.004"]) == 2  # metres: gone
    assert main(["montecarlo", "--com-offset-mm", "200"]) == 2
    assert "centre-of-mass offset (mm)" in capsys.readouterr().err


def test_a_good_robot_file_is_said_valid_with_what_it_describes(tmp_path: Path) -> None:
    """`python -m omburo.sim_hw.robot_file FILE` printed nothing for a good file; another wiring
    (tests/robots/usart3-pc5.toml) is described as that file says, not as this board is."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    for name, usart, pin in (("robots/omburo.toml", 1, "PA0"),
                             ("tests/robots/usart3-pc5.toml", 3, "PC5")):  # fmt: skip
        proc = subprocess.run([sys.executable, "-m", "omburo.sim_hw.robot_file", str(root / name)],
                              capture_output=True, text=True, timeout=60)  # fmt: skip
        assert proc.returncode == 0 and proc.stderr == "", proc.stderr
        lines = proc.stdout.splitlines()
        assert lines[0].endswith("a valid robot file"), lines
        assert f"servo bus on USART{usart} (RS-485 direction pin {pin})" in lines[1], lines
        assert "IDs" in lines[2] and "bps" in lines[3], lines


# -- figures: what each says, read off the figure before it is saved -------------------


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> list:
    """The figures ``plots`` and the campaigns save, kept open for the test to read."""
    import matplotlib.pyplot as plt

    from omburo.host.experiments import plots

    figs: list = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig) or path)
    yield figs
    for fig in figs:
        plt.close(fig)


@pytest.fixture(scope="module")
def two_runs():
    """The circle path on sil, a run that stands and one that falls (a 60 N push): 3 s each."""
    from omburo.host.experiments.runner import with_options
    from omburo.host.experiments.scenarios import experiment
    from omburo.host.targets import make_target

    sil, circle = make_target("sil"), experiment("path-following")[1]
    stands = sil.run(with_options(circle, {"duration_s": 3}))
    falls = sil.run(with_options(circle, {"duration_s": 3, "push": ["1,0.2,60,0,0"]}))
    assert not stands.metrics()["fell"] and falls.metrics()["fell"]
    return stands, falls


def _texts(fig) -> str:
    return " ".join(t.get_text() for t in fig.findobj(match=lambda a: hasattr(a, "get_text")))


def test_fig8_marks_where_a_run_fell(drawn, two_runs, tmp_path: Path) -> None:
    from omburo.host.experiments.plots import fell_at, plot_path_following

    stands, falls = two_runs
    plot_path_following(tmp_path / "f.png", [falls, stands], "sil target")
    fig = drawn[0]
    t = falls.t[fell_at(falls)]
    assert f"fell at {t:.1f} s" in fig._suptitle.get_text()
    fallen, standing = fig.axes[:2]
    assert f"fell ({t:.1f} s)" in [x.get_text() for x in fallen.get_legend().get_texts()]
    assert "fell" not in " ".join(x.get_text() for x in standing.get_legend().get_texts())
    assert fig._suptitle.get_text().startswith("Fig. 8. Path following (sil target).")


def test_fig9_quotes_the_lean_where_the_robot_stood_as_the_terminal_does(
    drawn, two_runs, tmp_path: Path
) -> None:
    from omburo.host.experiments.plots import plot_incline
    from omburo.host.experiments.runner import paper_comparison

    stands, falls = two_runs
    slopes = [
        {"gamma_deg": 0.0, "lean_deg": 0.3, "lean_eq13_deg": 0.0, "held": True, "fell": False,
         "rolled_m": 0.0},
        {"gamma_deg": 30.0, "lean_deg": 14.0, "lean_eq13_deg": 19.5, "held": False,
         "fell": True, "rolled_m": 1.0},
    ]  # fmt: skip
    plot_incline(tmp_path / "f.png", [stands, falls], "sil target", slopes)
    title = drawn[0]._suptitle.get_text()
    terminal = dict((m, v) for m, v, _ in paper_comparison("incline", {"slopes": slopes}))
    assert terminal["lean vs eq. (13), worst where it stood"] == "0.30 deg"
    assert "within 0.30 deg of eq. (13) where it stood" in title, title  # not 5.50


def test_fig6_legend_is_off_the_traces(drawn, two_runs, tmp_path: Path) -> None:
    from omburo.host.experiments.plots import plot_disturbance
    from omburo.host.experiments.runner import custom_scenario
    from omburo.host.targets import make_target

    run = make_target("sil").run(custom_scenario({"duration_s": 4, "push": ["1,0.1,4,0,0"]}))
    plot_disturbance(tmp_path / "f.png", [run], "sil target")
    fig = drawn[0]
    fig.canvas.draw()
    for ax in fig.axes:
        legend = ax.get_legend().get_window_extent()
        assert legend.x0 >= ax.get_window_extent().x1, "the legend covers the axes"
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert len(labels) == len(set(labels)), f"an entry twice in the legend: {labels}"


def test_montecarlo_figure_is_a_page_and_names_only_what_happened(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    from omburo.host.campaigns import montecarlo as mc

    made: list = []
    real = plt.Figure.savefig
    records = [
        {"circle_m": 0.01 + 0.001 * i, "fell": False, "success": True,
         "relative": {"l": 0.01 * i}, "imu_bias_roll_deg": 0.1 * i, "com_offset_y_m": 1e-4 * i}
        for i in range(10)
    ]  # fmt: skip
    summary = {"influence": [{"name": n} for n in ("imu_bias_roll_deg", "com_offset_y_m", "l")],
               "criterion": {"circle_m": 0.045, "window_s": 5.0}, "runs": 10,
               "success_rate": 1.0, "falls": 0, "target": "sil"}  # fmt: skip

    def keep(fig, *a, **k):
        made.append(fig)
        return real(fig, *a, **k)

    plt.Figure.savefig = keep  # type: ignore[method-assign]
    try:
        mc.plot_campaign(tmp_path / "mc.png", summary, records)
    finally:
        plt.Figure.savefig = real  # type: ignore[method-assign]
    fig = made[0]
    w, h = fig.get_size_inches()
    assert w / h < 2.5, (w, h)  # a page, not a 2750 x 462 strip (6:1)
    legends = " ".join(_texts(ax.get_legend()) for ax in fig.axes if ax.get_legend())
    assert "failure" not in legends and "success" in legends
    labels = [ax.get_xlabel() for ax in fig.axes]
    assert "com offset y (mm)" in labels  # in mm, as --com-offset-mm
    plt.close(fig)


def test_faults_heatmap_orders_each_kind_on_its_own_axis(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    from omburo.host.campaigns import faults

    def cell(fault, link, rate=None, dur=None, error=None, balanced=True):
        return {"fault": fault, "link": link, "rate": rate, "duration_s": dur, "error": error,
                "balanced": balanced, "torque_off_s": None if balanced else 0.03,
                "rule_met": True, "max_tilt_deg": 2.0}  # fmt: skip

    cells = [cell("dropout", "imu", dur=1.0, balanced=False), cell("dropout", "imu", dur=0.01),
             cell("byte_error", "imu", rate=1e-2, balanced=False),
             cell("byte_error", "imu", rate=1e-5), cell("dropout", "dynamixel", dur=0.016),
             cell("servo_error", "dynamixel", error="overload", balanced=False)]  # fmt: skip
    made: list = []
    real = plt.Figure.savefig
    plt.Figure.savefig = lambda fig, *a, **k: made.append(fig)  # type: ignore[method-assign]
    try:
        faults.heatmap({"cells": cells, "all_rules_met": True, "target": "host"}, tmp_path)
    finally:
        plt.Figure.savefig = real  # type: ignore[method-assign]
    fig = made[0]
    ticks = {ax.get_title(): [t.get_text() for t in ax.get_xticklabels()] for ax in fig.axes}
    assert ticks == {
        "corrupted bytes": ["1e-05", "0.01"],
        "dropouts": ["0.01 s", "0.016 s", "1 s"],
        "servo alarms": ["overload"],
    }
    assert "not run" in _texts(fig)  # the dropout of 0.016 s ran on the servo bus only
    assert fig._suptitle.get_text().startswith("Fault campaign (host target).")
    plt.close(fig)


def test_fidelity_text_reads_as_a_person_writes_and_says_a_run_fell() -> None:
    """`circle_diameter_m 0.045 0.0168` was the text: now "circle diameter, cm  4.5  1.68",
    and a run that fell is said to have (the JSON keeps the SI names)."""
    from omburo.host.cli.fidelity import _text
    from omburo.host.experiments.fidelity import FidelityRun, _rows

    rows = _rows(
        [
            (FidelityRun("station-keeping", 0, "realistic", 0, None), {"circle_diameter_m": 0.0168,
             "frequency_ratio": 2.0, **{f"theta{k}_{q}": 0.1 for k in (1, 2)
                                        for q in ("frequency_hz", "amplitude_deg", "mean_deg")}}),
            (FidelityRun("path-following", 0, "realistic", 0, None), {"scenario": "path-triangle",
             "lateral_rms_m": 0.031, "lateral_max_m": 0.09, "jaggedness_m": 0.0004, "fell": True}),
        ]
    )  # fmt: skip
    text = _text({"profile": {"name": "realistic"}, "target": "host", "seed": 0,
                  "experiments": rows, "ablation": []})  # fmt: skip
    circle = next(line for line in text.splitlines() if "circle" in line).split()
    assert circle[1:5] == ["circle", "diameter,", "cm", "4.5"] and circle[5] == "1.68", circle
    assert "fell: path-triangle" in text and "_m" not in text
    assert next(line for line in text.splitlines() if "fell (path-triangle)" in line).endswith(
        "no          yes"
    )


def test_the_virtual_board_defaults_to_its_build_for_ptys_and_says_a_wrong_pairing() -> None:
    """`omburo virtual-board` with its defaults ran the robot's build (1.6 ms bus timeout)
    and the firmware stopped on servo_timeout within seconds over ptys (docs/hil.md builds
    DXL_TIMEOUT_US=7000 for it): the default is now that build, and an image of this
    firmware with a shorter timeout is said to be the wrong one, and why."""
    import shutil
    import subprocess
    import sys

    from omburo.host.targets.simavr import ROOT, build_elf
    from omburo.sim_hw.avr.virtual_board import PTY_DXL_TIMEOUT_US, pairing_note

    build = ROOT / "build"
    assert pairing_note(build / f"avr-dxl{PTY_DXL_TIMEOUT_US}" / "omburo.elf") is None
    for short in (build / "avr" / "omburo.elf", build / "avr-usart3-pc5-dxl3000" / "x.elf"):
        note = pairing_note(short)
        assert note is not None and "servo_timeout" in note and str(PTY_DXL_TIMEOUT_US) in note
    assert pairing_note(Path("sketch.ino.elf")) is None  # a foreign firmware: its own timing
    if shutil.which("avr-gcc") is None:
        pytest.skip("needs avr-gcc (make setup)")
    robot = ROOT / "tests" / "robots" / "usart3-pc5.toml"
    elf = build_elf(robot, PTY_DXL_TIMEOUT_US)  # the image the defaults of --robot FILE run
    assert elf == build / f"avr-usart3-pc5-dxl{PTY_DXL_TIMEOUT_US}" / "omburo.elf"
    assert elf.is_file()
    cmd = [sys.executable, "-m", "omburo.host.cli", "virtual-board", "--duration", "0.3"]
    default = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert default.returncode == 0, default.stderr
    assert f"avr-dxl{PTY_DXL_TIMEOUT_US}/omburo.elf" in default.stderr
    assert set(json.loads(default.stdout.splitlines()[0])) == {"telemetry", "dynamixel", "imu"}
    wrong = subprocess.run([*cmd, "--elf", str(build_elf())], capture_output=True, text=True,
                           timeout=300)  # fmt: skip
    assert wrong.returncode == 0 and "servo_timeout" in wrong.stderr, wrong.stderr


# -- logs: each target's CSV holds the columns docs/logs.md marks for it ----------------


def documented_columns(source: str) -> list[str]:
    """The CSV columns docs/logs.md marks for ``source`` (sil, host, simavr, sketch, board,
    monitor), in the table's order."""
    import re

    text = (Path(__file__).resolve().parents[2] / "docs" / "logs.md").read_text()
    table = text.split("## CSV columns", 1)[1].split("\n## ", 1)[0]
    lines = [line for line in table.splitlines() if line.startswith("|")]
    heads = [c.strip() for c in lines[0].strip("|").split("|")]
    out = []
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[heads.index(source)] == "x":
            out.append(re.fullmatch(r"`(.+)`", cells[0])[1])
    return out


def _csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    import csv

    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return list(rows[0]), rows


@pytest.mark.parametrize("target", ["sil", "host", "simavr"])
def test_each_targets_csv_holds_the_columns_the_doc_marks_and_fills_them(
    target: str, tmp_path: Path
) -> None:
    """On the host target 24 of 43 columns were empty on every row, core_fault_name
    included in a run where the firmware faulted: a column a target cannot fill is absent,
    every other one filled (on every row after the firmware's first telemetry frame). The
    run: released 2 degrees off, pushed over at 1 s (60 N), so the firmware faults."""
    import shutil

    from omburo.host.experiments.logs import write_log
    from omburo.host.experiments.runner import custom_scenario
    from omburo.host.targets import make_target

    if target == "simavr" and shutil.which("avr-gcc") is None:
        pytest.skip("needs avr-gcc (make setup)")
    sc = custom_scenario({"duration_s": 2.5, "theta0_deg": "2,0", "push": ["1,0.2,60,0,0"]})
    run = make_target(target).run(sc)
    header, rows = _csv(write_log(tmp_path / "r.csv", run))
    assert header == documented_columns(target)
    told = rows[5:]  # after the boot's first frames (the host target's first comes at 8 ms)
    for column in header:
        assert all(r[column] != "" for r in told), f"{column} empty in a row"
    if target != "sil":  # the firmware's fault named in its column, as it said it
        assert {r["core_fault_name"] for r in rows} - {"none"}, "no fault in the log"


def test_a_boards_log_holds_the_frame_columns_the_doc_marks() -> None:
    from omburo.host.experiments.logs import FRAME_COLUMNS, LOG_FIELDS, frame_row
    from omburo.host.firmware.telemetry import COUNTER_NAMES, TelemetryFrame

    f = TelemetryFrame(seq=3, t_us=8000, theta=(819, -410), dtheta=(100, -50),
                       enc_pos=(2048, 2100), enc_speed=(5, 0x405), goal_torque=(120, 0x450),
                       u=(512, -256), flags=0x0F, state=1, imu_step=6, dxl_step=21,
                       core_mode=1, core_fault=0, app_fault=0, fault_id=0, fault_info=0,
                       servo_error=(0, 0), counters=dict.fromkeys(COUNTER_NAMES, 0))  # fmt: skip
    assert set(frame_row(f)) == set(FRAME_COLUMNS)
    assert [c for c in LOG_FIELDS if c in FRAME_COLUMNS] == documented_columns("monitor")
    board = documented_columns("board")
    assert set(FRAME_COLUMNS) <= set(board) and "motor_torque_1_Nm" not in board


def test_target_check_raises_as_docs_api_md_says() -> None:
    """docs/api.md said `Target.check` returns an error; it raises one (a ValueError, so a
    command turns it into one line) and returns None for a scenario it can run."""
    from omburo.host.experiments.runner import custom_scenario
    from omburo.host.targets import UnsupportedScenarioError, make_target

    text = (Path(__file__).resolve().parents[2] / "docs" / "api.md").read_text()
    assert "None; raises `UnsupportedScenarioError` (a `ValueError`)" in text
    sil = make_target("sil")
    assert sil.check(custom_scenario({})) is None
    with pytest.raises(UnsupportedScenarioError, match="device_faults") as err:
        sil.check(custom_scenario({"fault": ["servo_overload:1@2"]}))
    assert isinstance(err.value, ValueError)

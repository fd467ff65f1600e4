"""What a user sees (issue 16): exit status per criterion, the figures, the logs (CSV layout,
MCAP read back), the animation, scenarios from the command line.

Runs use the sil target (the C core against the plant, ~80x real time) and short durations:
what is tested is the plumbing and the criteria, not the controller.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from omburo.host.experiments import logs
from omburo.host.experiments.runner import (
    criteria,
    custom_scenario,
    load_scenario_file,
    run_experiment,
    with_options,
)
from omburo.host.experiments.scenarios import PAPER, Push, Scenario, station_keeping
from omburo.host.targets import make_target

pytestmark = pytest.mark.ffi

OMBURO = [sys.executable, "-m", "omburo.host.cli"]


def _omburo(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*OMBURO, *argv], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def short_run():
    """A 2 s sil run released 2 degrees off, with a small push: everything moves."""
    sc = custom_scenario({"theta0_deg": "2,-1", "push": ["1,0.1,2,1,0"], "duration_s": 2.0})
    return make_target("sil").run(sc, 0)


# -- exit status ------------------------------------------------------------------------
def test_exit_0_when_every_criterion_held() -> None:
    proc = _omburo("run", "custom", "--target", "sil", "--duration", "3", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["passed"] is True
    assert {c["name"] for c in out["criteria"]} == {"max_tilt_deg", "firmware_faults"}
    assert all(set(c) == {"name", "value", "limit", "held"} for c in out["criteria"])


def test_exit_1_when_the_robot_fell_and_the_json_says_which() -> None:
    # 30 N for 0.1 s on the body: 3 N s, far beyond what the wheel recovers from
    proc = _omburo("run", "custom", "--target", "sil", "--duration", "4", "--push",
                   "1,0.1,30,0,0", "--json")  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    failed = {c["name"] for c in json.loads(proc.stdout)["criteria"] if not c["held"]}
    assert {"max_tilt_deg", "recovery_time_s (push 1)"} <= failed


def test_criteria_of_the_paper() -> None:
    """Each paper criterion fails on its own: a recovery over 3 s, a circle over 4.5 cm, a
    slope below 30 degrees not held; a firmware fault in a healthy run."""
    ok = {"max_tilt_deg": 5.0, "fell": False, "faults": []}
    pushed = Scenario("disturbance", 25.0, pushes=(Push(8, 0.1, (6, 0, 0)),))
    rec = criteria("disturbance", [ok | {"recovery_times_s": [3.2]}], [pushed])
    assert [c["held"] for c in rec if c["name"].startswith("recovery")] == [False]
    rec = criteria("disturbance", [ok | {"recovery_times_s": [2.9]}], [pushed])
    assert all(c["held"] for c in rec)
    sk = station_keeping()
    wide = criteria("station-keeping", [ok | {"circle_diameter_m": 0.046}], [sk])
    assert [c["name"] for c in wide if not c["held"]] == ["circle_diameter_m"]
    short = criteria("station-keeping", [ok | {"circle_diameter_m": 0.2}], [sk.with_(duration_s=5)])
    assert all(c["held"] for c in short)  # not settled: the circle is not judged
    slope = Scenario("incline-25", 20.0)
    inc = criteria("incline", [ok | {"gamma_deg": 25.0, "held": False}], [slope])
    assert [c["name"] for c in inc if not c["held"]] == ["incline-25: held"]
    fault = criteria("station-keeping", [ok | {"faults": [3]}], [sk.with_(duration_s=5)])
    assert [c["name"] for c in fault if not c["held"]] == ["firmware_faults"]
    injected = sk.with_(duration_s=5, device_faults=("servo_mute:1@1",))
    assert "firmware_faults" not in {c["name"] for c in criteria("x", [ok], [injected])}
    assert PAPER["recovery_time_s"] == 3.0 and PAPER["circle_diameter_m"] == 0.045


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--theta0-deg", "3,x"], "--theta0-deg"),
        (["--fault", "bogus@1"], "--fault"),
        (["--push", "1,2"], "--push"),
        (["--incline-deg", "95"], "--incline-deg"),
        (["--log", "x.txt"], "--log"),
        (["--animate", "x.avi"], "--animate"),
    ],
)
def test_bad_scenario_options_exit_2_in_one_line(argv: list[str], option: str) -> None:
    proc = _omburo("run", "custom", "--target", "sil", *argv, timeout=60)
    assert proc.returncode == 2
    assert option in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_montecarlo_exits_1_under_min_success(capsys) -> None:
    from omburo.host.cli import main

    base = ["montecarlo", "--runs", "2", "--duration", "1", "--executor", "serial", "--json"]
    # a 0.01 mm circle: no run keeps station that well, the success rate is 0
    assert main([*base, "--circle-cm", "0.001"]) == 1
    s = json.loads(capsys.readouterr().out)
    assert s["success_rate"] == 0.0 and s["passed"] is False
    assert main([*base, "--circle-cm", "0.001", "--min-success", "0"]) == 0
    capsys.readouterr()
    assert main([*base, "--min-success", "1.5"]) == 2


# -- scenarios from the command line ---------------------------------------------------
def test_options_map_to_the_scenario_as_sim_hw_names_them(tmp_path: Path) -> None:
    sc = with_options(
        station_keeping(),
        {"theta0_deg": "1.5,-0.5", "imu_bias_deg": "0.3,1.2", "com_offset_mm": [4, -3],
         "push": ["8,0.1,6,0,0"], "incline_deg": 10, "fault": ["servo_overload:1@2"],
         "pi": False},
    )  # fmt: skip
    assert sc.theta0_deg == (1.5, -0.5)
    assert sc.imu_bias_deg == (0.3, 1.2)  # P,R: the scenario's (pitch, roll), docs/model.md
    assert sc.com_offset_m == pytest.approx((0.004, -0.003))
    assert sc.pushes == (Push(8.0, 0.1, (6.0, 0.0, 0.0)),)
    assert sc.incline.gamma == pytest.approx(math.radians(10))
    assert sc.device_faults == ("servo_overload:1@2",) and sc.pi_enabled is False
    f = tmp_path / "s.toml"
    f.write_text('name = "mine"\nduration_s = 5\ntheta0_deg = [2, 0]\npush = ["1,0.1,3,0,0"]\n')
    mine = custom_scenario(load_scenario_file(f))
    assert (mine.name, mine.duration_s, mine.theta0_deg) == ("mine", 5.0, (2.0, 0.0))
    f.write_text("theta0 = [2, 0]\n")
    with pytest.raises(ValueError, match="unknown key 'theta0'"):
        load_scenario_file(f)


# within the engine's fall angle (80 deg): released beyond it the body starts on the ground
@given(st.floats(-79.9, 79.9), st.floats(-79.9, 79.9))
def test_pair_options_read_back_what_is_printed(a: float, b: float) -> None:
    sc = with_options(Scenario("x", 1.0), {"theta0_deg": f"{a!r},{b!r}"})
    assert sc.theta0_deg == (a, b)


# -- logs -------------------------------------------------------------------------------
UNIT_SUFFIXES = ("_s", "_rad", "_rad_s", "_m", "_m_s", "_Nm", "_word", "_count", "_name")


def test_every_csv_column_carries_its_unit_and_monitor_shares_the_layout() -> None:
    assert all(name.endswith(UNIT_SUFFIXES) for name in logs.LOG_FIELDS), logs.LOG_FIELDS
    assert len(set(logs.LOG_FIELDS)) == len(logs.LOG_FIELDS)
    from omburo.host.firmware.telemetry import COUNTER_NAMES, TelemetryFrame

    f = TelemetryFrame(seq=3, t_us=8000, theta=(819, -410), dtheta=(100, -50),
                       enc_pos=(2048, 2100), enc_speed=(5, 0x405), goal_torque=(120, 0x450),
                       u=(512, -256), flags=0x0F, state=1, imu_step=6, dxl_step=21,
                       core_mode=1, core_fault=0, app_fault=0, fault_id=0, fault_info=0,
                       servo_error=(0, 0), counters=dict.fromkeys(COUNTER_NAMES, 0))  # fmt: skip
    row = logs.frame_row(f)
    assert set(row) <= set(logs.LOG_FIELDS)
    assert row["goal_torque_2_word"] == 0x450 and row["u1_Nm"] == 0.5  # 512 / 2^10


def test_the_csv_holds_the_commands(short_run, tmp_path: Path) -> None:
    import csv

    path = logs.write_log(tmp_path / "r.csv", short_run)
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == len(short_run.t)  # its columns: tests/host/test_first_hour.py
    words = {int(r["goal_torque_1_word"]) for r in rows}
    assert len(words) > 10  # the firmware's goal words change as it balances
    assert max(abs(float(r["motor_torque_1_Nm"])) for r in rows) > 0.01
    assert "seq_count" not in rows[0]  # a board's column: sil cannot fill it (docs/logs.md)


def test_mcap_reads_back_with_its_channels(short_run, tmp_path: Path) -> None:
    from mcap.reader import make_reader

    path = logs.write_log(tmp_path / "r.mcap", short_run)
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {"/state", "/imu", "/commands", "/telemetry", "/faults"}
        for c in topics.values():
            assert c.message_encoding == "json"
            assert summary.schemas[c.schema_id].encoding == "jsonschema"
            json.loads(summary.schemas[c.schema_id].data)  # a JSON schema
        counts = {topics[t].id: 0 for t in topics}
        first: dict[str, dict] = {}
        for _schema, channel, message in reader.iter_messages():
            counts[channel.id] += 1
            first.setdefault(channel.topic, json.loads(message.data))
    n = len(short_run.t)
    assert counts[topics["/state"].id] == counts[topics["/imu"].id] == n
    assert counts[topics["/commands"].id] == n and counts[topics["/faults"].id] == 1
    assert first["/imu"]["imu_pitch_rad"] == pytest.approx(short_run.imu_pitch_roll[0, 0])
    assert "goal_torque_1_word" in first["/commands"]
    # sil has no frame: its /telemetry holds what the core decided (docs/logs.md)
    assert "seq_count" not in first["/telemetry"] and "u1_Nm" in first["/telemetry"]
    assert first["/faults"]["fell"] is False


# -- animation and figures -------------------------------------------------------------
def test_animation_has_one_frame_per_25th_of_a_second(short_run, tmp_path: Path) -> None:
    from PIL import Image

    from omburo.host.experiments.animate import FPS, animate_run, frame_indices

    path = animate_run(tmp_path / "r.gif", short_run)
    expected = len(frame_indices(len(short_run.t), 1 / 125, FPS))
    assert expected == math.ceil(len(short_run.t) / 5)  # 125 Hz log, every 5th period
    with Image.open(path) as im:
        assert im.n_frames == expected


@pytest.mark.slow
def test_run_all_writes_one_distinct_figure_per_experiment(tmp_path: Path) -> None:
    """`run all` on sil (about 250 s of robot time, a few seconds here): the five figures
    under the paper's figure names, each linked once by the report, every path printed."""
    proc = _omburo("run", "all", "--target", "sil", "--out", str(tmp_path), timeout=300)
    assert proc.returncode in (0, 1), proc.stderr
    figures = sorted(p.name for p in tmp_path.glob("fig*.png"))
    assert figures == ["fig5-station-keeping.png", "fig6-disturbance.png",
                       "fig7-velocity-tracking.png", "fig8-path-following.png",
                       "fig9-incline.png"]  # fmt: skip
    report = (tmp_path / "report.md").read_text()
    assert all(report.count(f"]({name})") == 1 for name in figures)
    for name in figures:
        assert f"wrote {tmp_path / name}" in proc.stdout
        assert (tmp_path / name).stat().st_size > 20_000


def test_run_experiment_from_python_writes_what_it_names(tmp_path: Path) -> None:
    r = run_experiment("station-keeping", make_target("sil"), duration=2.0,
                       plot=tmp_path / "fig.png", log=tmp_path / "sk.csv")  # fmt: skip
    assert Path(r["plot"]).exists() and Path(r["log"]).exists()
    assert r["passed"] is True


def test_a_failed_criterion_reads_as_a_person_would_write_it() -> None:
    """The demo's "FAILED" lines and the report's list: a float to 4 significant digits, not
    its binary expansion (3.3520000000000003 was printed once); integers and words as they are."""
    from omburo.host.cli.run import failed_criteria
    from omburo.host.experiments.runner import criterion_text

    c = {"name": "recovery_time_s (push 1)", "value": 3.3520000000000003, "limit": 3.0,
         "held": False}  # fmt: skip
    assert criterion_text(c) == "recovery_time_s (push 1): 3.352 (limit 3)"
    assert failed_criteria({"criteria": [c, {**c, "held": True}]}) == [
        "FAILED recovery_time_s (push 1): 3.352 (limit 3)"
    ]
    assert criterion_text({"name": "fell", "value": True, "limit": False}) == (
        "fell: True (limit False)"
    )


def test_the_report_says_which_path_fell_and_compares_the_lean_where_the_robot_stood() -> None:
    """A path run that fell shows its RMS error marked as such, not as if it had followed
    the path; eq. (13)'s lean is a standing robot's, so a slope the robot fell on (its lean
    is then whatever the fall left) is not counted in the worst difference."""
    from omburo.host.experiments.runner import paper_comparison

    path = {"runs": [{"path_rms_error_m": 0.031, "fell": True},
                     {"path_rms_error_m": 0.021, "fell": False}]}  # fmt: skip
    assert paper_comparison("path-following", path)[0][1] == "3.1 cm (fell), 2.1 cm"
    slopes = [
        {"gamma_deg": 20.0, "held": True, "fell": False, "lean_deg": 13.3, "lean_eq13_deg": 13.0},
        {"gamma_deg": 30.0, "held": False, "fell": True, "lean_deg": 13.7, "lean_eq13_deg": 19.2},
    ]
    rows = dict((m, v) for m, v, _ in paper_comparison("incline", {"slopes": slopes}))
    assert rows["largest slope held"] == "20 deg"
    assert rows["lean vs eq. (13), worst where it stood"] == "0.30 deg"
    slopes[0]["fell"] = True
    rows = dict((m, v) for m, v, _ in paper_comparison("incline", {"slopes": slopes}))
    assert rows["lean vs eq. (13), worst where it stood"] == "fell on every slope"

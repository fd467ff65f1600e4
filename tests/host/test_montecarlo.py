"""Monte Carlo over model error (host/campaigns/montecarlo.py, omburo montecarlo).

The draws, bounds and summary are checked without the firmware; campaigns run the firmware's
C core (ffi) on short runs (2 s) so serial, process pool and a real Dask LocalCluster can be
compared exactly: each run is deterministic for its (seed, index), so results must be
bit-identical whatever executed them, not merely close.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from omburo.host.campaigns.executor import RunSeed
from omburo.host.campaigns.montecarlo import (
    BOUNDABLE,
    DEFAULT_PARAMS,
    Criterion,
    RunSpec,
    Spread,
    check_target,
    draw,
    parse_bounds,
    run_montecarlo,
    simulate,
    summarize,
)
from omburo.host.cli import main
from omburo.host.experiments.envelope import uncertain_values
from omburo.sim_hw.plant.params import PAPER
from omburo.sim_hw.profile import Profile

SHORT = Spread(duration_s=2.0)


# -- bounds and draws (no firmware) -------------------------------------------------------
def test_default_bounds_are_twenty_percent_on_the_listed_parameters() -> None:
    assert parse_bounds([]) == dict.fromkeys(DEFAULT_PARAMS, 0.2)


def test_bounds_override_add_and_all() -> None:
    b = parse_bounds(["l=0.1", "R=0.05", "all=0.3", "mu_g=0"])
    assert b["l"] == 0.3  # all= after l= wins: items apply in order
    assert b["R"] == 0.05 and b["mu_g"] == 0.0 and b["m_b"] == 0.3


@pytest.mark.parametrize(
    ("items", "message"),
    [
        (["foo=0.1"], "unknown plant parameter"),
        (["l=1"], r"fraction in \[0, 1\)"),
        (["l=1.5"], r"fraction in \[0, 1\)"),
        (["l=-0.1"], r"fraction in \[0, 1\)"),
        (["l=nan"], "finite"),
        (["l=abc"], "not a number"),
        (["l"], "expected NAME=FRAC"),
        (["I_wz=0.1"], "tied to I_wx"),
        (["g=0.1"], "not drawn"),
    ],
)
def test_bad_bounds_are_refused_with_the_reason(items: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_bounds(items)


def test_draws_stay_within_their_bounds() -> None:
    spread = Spread(parse_bounds(["l=0.1", "R=0.02"]), imu_bias_deg=1.5, com_offset_m=0.004)
    nominal = PAPER.as_dict()
    for i in range(200):
        d = draw(RunSpec(RunSeed(5, i), spread))
        for name, rel in d.relative.items():
            assert abs(rel) <= spread.bounds[name]
            assert math.isclose(getattr(d.params, name), nominal[name] * (1 + rel))
        assert d.params.I_wz == d.params.I_wx  # the model's wheel symmetry
        assert abs(d.extras["imu_bias_pitch_deg"]) <= 1.5
        assert abs(d.extras["com_offset_y_m"]) <= 0.004
        assert abs(d.extras["tilt0_roll_deg"]) <= 3.0
    assert d.params.n == PAPER.n and d.params.g == PAPER.g


def test_a_zero_bound_does_not_shift_the_other_numbers_of_a_run() -> None:
    # The draw order is fixed, so dropping one parameter leaves every other one as it was:
    # a worst case stays the same robot when the user narrows the study.
    full = draw(RunSpec(RunSeed(9, 4), Spread()))
    less = draw(RunSpec(RunSeed(9, 4), Spread(parse_bounds(["l=0"]))))
    assert "l" not in less.relative and less.params.l == PAPER.l
    assert {k: v for k, v in full.relative.items() if k != "l"} == less.relative
    assert full.extras == less.extras and full.noise_seed == less.noise_seed


def test_different_seeds_give_different_robots() -> None:
    a = draw(RunSpec(RunSeed(0, 0)))
    assert a == draw(RunSpec(RunSeed(0, 0)))
    assert a.relative != draw(RunSpec(RunSeed(1, 0))).relative
    assert a.relative != draw(RunSpec(RunSeed(0, 1))).relative


SOURCED = Spread(imperfections="sourced")


def test_sourced_imperfections_are_drawn_over_the_envelope_ranges() -> None:
    # Each imperfection within the range docs/model.md gives it (the envelope's one
    # definition), set in the run's profile; the ranges are wide (a decade and more), so
    # 60 runs that all stayed in the lower or upper half of one would mean it is not drawn.
    ranges = {u.key: (u.low, u.high) for u in uncertain_values()}
    seen: dict[str, list[float]] = {k: [] for k in ranges}
    for i in range(60):
        d = draw(RunSpec(RunSeed(3, i), SOURCED, target="host", profile="realistic"))
        assert set(d.imperfections) == set(ranges)
        for key, v in d.imperfections.items():
            lo, hi = ranges[key]
            assert lo <= v <= hi, key
            seen[key].append((v - lo) / (hi - lo))
        imu = Profile.named(d.profile).setting("imu_filter")
        assert imu.enabled and dict(imu.values)["time_constant_s"] == pytest.approx(
            d.imperfections["imu_filter.time_constant_s"]
        )
        # Table II's axle viscosity counted 0..1 times, on top of its own +-20 %
        frac = d.imperfections["plant.axle_viscosity"]
        assert d.params.mu_1 == pytest.approx(PAPER.mu_1 * (1 + d.relative["mu_1"]) * frac)
    for key, u in seen.items():
        assert min(u) < 0.5 < max(u), key


def test_sourced_imperfections_do_not_move_the_other_draws() -> None:
    # drawn after the others: a fixed and a sourced campaign share their robots' plant,
    # bias, offset, tilt and noise, so a failure is the imperfections', not another robot's
    fixed = draw(RunSpec(RunSeed(9, 4), Spread(), target="host", profile="realistic"))
    sourced = draw(RunSpec(RunSeed(9, 4), SOURCED, target="host", profile="realistic"))
    assert fixed.relative == sourced.relative and fixed.extras == sourced.extras
    assert fixed.imperfections == {} and fixed.profile == "realistic"
    assert fixed.noise_seed == sourced.noise_seed


def test_sourced_imperfections_need_a_target_with_devices() -> None:
    for target in ("host", "simavr"):
        check_target(target, SOURCED)
    with pytest.raises(ValueError, match="target sil has ideal torque sources"):
        check_target("sil", SOURCED)


def test_replay_command_names_the_imperfections_where_not_the_default() -> None:
    # the default is sourced on host and simavr, fixed on sil: a replay must say otherwise
    assert SOURCED.options("host") == [] and SOURCED.options("sil")[-1] == "sourced"
    assert Spread().options("simavr") == ["--imperfections", "fixed"]
    assert Spread().options("sil") == []


def _record(index: int, fell: bool, circle: float | None, limit: float = 0.045) -> dict[str, Any]:
    return {"index": index, "campaign_seed": 0, "relative": {"l": 0.01 * index},
            "params": {}, "fell": fell, "diverged": False, "circle_m": circle,
            "success": (not fell) and circle is not None and circle <= limit,
            "max_tilt_deg": 2.0, "final_distance_m": 0.0,
            "imu_bias_pitch_deg": 0.0, "imu_bias_roll_deg": 0.0, "com_offset_x_m": 0.0,
            "com_offset_y_m": 0.0, "tilt0_pitch_deg": 0.0, "tilt0_roll_deg": 0.0}  # fmt: skip


def test_summary_counts_percentiles_and_worst_first_falls() -> None:
    records = [_record(i, False, 0.01 * (i + 1)) for i in range(5)]  # 1..5 cm
    records[2] = _record(2, True, None)
    s = summarize(records, Spread(), Criterion(), worst=3)
    assert s["runs"] == 5 and s["falls"] == 1
    assert s["successes"] == 3 and s["outside_circle"] == 1  # 5 cm > 4.5 cm
    assert s["success_rate"] == pytest.approx(0.6)
    assert s["circle_diameter_m"]["runs"] == 4 and s["circle_diameter_m"]["max"] == 0.05
    assert s["circle_diameter_m"]["p50"] == pytest.approx(0.03)  # median of 1, 2, 4, 5 cm
    assert [w["index"] for w in s["worst"]] == [2, 4, 3]
    assert s["worst"][0]["replay"] == "omburo montecarlo --seed 0 --replay 2"


def test_replay_command_carries_the_distribution_options() -> None:
    spread = Spread(parse_bounds(["l=0.1"]), imu_bias_deg=1.0, duration_s=5.0)
    s = summarize([_record(0, False, 0.01)], spread, Criterion(circle_m=0.03), worst=1)
    assert s["worst"][0]["replay"] == (
        "omburo montecarlo --seed 0 --replay 0 --bounds l=0.1 --imu-bias-deg 1 --duration 5"
        " --circle-cm 3"
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--runs", "0"], "--runs: an integer >= 1"),
        (["--runs", "4", "--bounds", "mass=0.1"], "'mass': unknown plant parameter"),
        (["--runs", "4", "--bounds", "l=1.0"], r"fraction in \[0, 1\)"),
        (["--runs", "4", "--imu-bias-deg", "-1"], "--imu-bias-deg: a number in"),
        (["--runs", "4", "--workers", "0"], "--workers: an integer >= 1"),
        (["--runs", "4", "--scheduler", "tcp://x:1"], "--scheduler needs --executor dask"),
        ([], "--runs N is required"),
        (["--runs", "4", "--imperfections", "sourced"], "target sil has ideal torque"),
    ],
)
def test_cli_refuses_bad_options(argv: list[str], message: str, capsys) -> None:
    assert main(["montecarlo", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("omburo montecarlo: ")
    assert re.search(message, err), err


# -- campaigns through the firmware's core -----------------------------------------------
@pytest.fixture(scope="module")
def serial_campaign() -> tuple[dict[str, Any], list[dict[str, Any]]]:
    return run_montecarlo(8, seed=21, spread=SHORT, executor="serial", progress=False)


@pytest.mark.ffi
def test_process_pool_and_serial_give_identical_results(serial_campaign) -> None:
    summary, serial = serial_campaign
    pooled_summary, pooled = run_montecarlo(
        8, seed=21, spread=SHORT, executor="process", workers=2, progress=False
    )
    assert pooled == serial
    timing = {"executor", "workers", "wall_s", "runs_per_s"}
    assert {k: v for k, v in pooled_summary.items() if k not in timing} == {
        k: v for k, v in summary.items() if k not in timing
    }
    other = run_montecarlo(8, seed=22, spread=SHORT, executor="serial", progress=False)[1]
    assert [r["relative"] for r in other] != [r["relative"] for r in serial]
    assert all(o["circle_m"] != s["circle_m"] for o, s in zip(other, serial, strict=True))


@pytest.mark.ffi
def test_dask_local_cluster_gives_identical_results(serial_campaign) -> None:
    # A real LocalCluster: two worker processes, each importing the package (and the
    # firmware's C through OMBURO_FFI_DIR, inherited from this process); closed on exit.
    from omburo.host.campaigns.executor import DaskExecutor, run_campaign, run_seeds
    from omburo.host.campaigns.montecarlo import run_one

    _, serial = serial_campaign
    specs = [RunSpec(s, SHORT, Criterion()) for s in run_seeds(21, 8)]
    with DaskExecutor(workers=2) as ex:
        assert ex.workers == 2
        client = ex.client
        records = run_campaign(run_one, specs, ex, progress=False)
        pids = set(client.run(os.getpid).values())
    assert records == serial
    assert len(pids) == 2 and os.getpid() not in pids
    assert client.status == "closed"


@pytest.mark.ffi
def test_replay_reproduces_a_worst_run_exactly(serial_campaign) -> None:
    summary, records = serial_campaign
    worst = summary["worst"][0]
    again, run = simulate(RunSpec(RunSeed(21, worst["index"]), SHORT, Criterion()))
    assert again == records[worst["index"]]
    assert run is not None and len(run.t) == 250  # 2 s at 125 Hz, did not stop early


@pytest.mark.ffi
def test_the_criterion_fails_runs_that_fall_or_wander() -> None:
    # Released at up to 25 degrees the unchanged gains cannot catch every robot (the motors
    # saturate): falls must be counted, not hidden. 12 runs: with seed 0, 1 in 3 falls, so
    # a campaign with no failure would mean the fall detection is broken.
    s, records = run_montecarlo(12, 0, Spread(tilt_deg=25.0, duration_s=3.0),
                                executor="serial", progress=False)  # fmt: skip
    assert s["falls"] >= 1 and s["success_rate"] < 1.0
    assert all(not r["success"] for r in records if r["fell"])
    # the gentle default robot at the paper's spread keeps station in all 8 runs, judged as
    # station keeping is (docs/fil.md, "The criteria"): the circle of the last 10 s of a run
    # of 15 s or more, after the paper's robot "quickly corrected" its release. Not on
    # SHORT's 2 s runs: their window, the second second after a release 3 degrees off, is
    # the release itself, which a wheel-mode build (motor.mode = "wheel") takes longer to
    # settle (seed 21, run 2: 8.8 cm there, 0.36 cm over the last 10 s of 20 s).
    settled, paper = Spread(duration_s=20.0), Criterion(window_s=10.0)
    records = run_montecarlo(8, 21, settled, paper, executor="serial", progress=False)[1]
    assert all(r["success"] for r in records), [r["circle_m"] for r in records]


@pytest.mark.ffi
@pytest.mark.torque_law  # the law's u as motor torques: a wheel build's u are speeds (None)
def test_a_run_whose_motors_chatter_fails_on_its_torque_alone(monkeypatch, capsys) -> None:
    """The criterion that let a chattering controller pass 300 of 300 (docs/campaigns.md): a
    real run of the core (its circle well within 4.5 cm) whose motors' torques are replaced
    by a 25 Hz counter-rotating chatter of 1.92 N m standard deviation (the observer build's
    u1, docs/controller.md) fails, is counted over the torque limit and not outside the
    circle, ranks worst, and its replay says so; unchanged, the same run passes with its
    motors under half the limit (its window, the second second after a release 3 degrees
    off, still catches the body: 0.42 N m; a settled robot needs about a tenth of the limit,
    metrics.py)."""
    from omburo.host.campaigns import montecarlo

    spec = RunSpec(RunSeed(21, 0), SHORT, Criterion())
    honest, run = simulate(spec)
    assert run is not None and honest["success"] and honest["circle_m"] < 0.045
    assert max(honest["torque_rms_Nm"]) < 0.5 * Criterion().torque_rms_Nm
    real = montecarlo._target("sil")

    class Chattering:
        def run(self, sc: Any, seed: int, params: Any) -> Any:
            r = real.run(sc, seed=seed, params=params)
            swing = 1.92 * math.sqrt(2) * np.sin(2 * math.pi * 25.0 * r.t)
            r.motor_torque = np.column_stack([swing, -swing])
            return r

    monkeypatch.setattr(montecarlo, "_target", lambda name: Chattering())
    record, _ = simulate(spec)
    assert record["circle_m"] == honest["circle_m"]  # the same wheel path: only the torques
    assert not record["success"], record
    # the window (the last 1 s of 2 s) holds 125 samples: 25 whole periods of 5
    assert record["torque_rms_Nm"] == pytest.approx([1.92, 1.92], rel=1e-9)
    others = [honest | {"index": i} for i in range(1, 4)]
    s = summarize([record, *others], SHORT, Criterion(), worst=2)
    assert (s["successes"], s["over_torque"], s["outside_circle"]) == (3, 1, 0)
    assert s["worst"][0]["index"] == 0 and s["torque_rms_Nm"]["max"] == pytest.approx(1.92)
    assert main(["montecarlo", "--seed", "21", "--replay", "0", "--duration", "2",
                 "--json"]) == 0  # fmt: skip
    again = json.loads(capsys.readouterr().out)
    assert again["success"] is False and again["torque_rms_Nm"] == record["torque_rms_Nm"]


@pytest.mark.ffi
def test_cli_json_and_plot(tmp_path: Path, capsys) -> None:
    plot = tmp_path / "mc.png"
    argv = ["montecarlo", "--runs", "4", "--duration", "2", "--executor", "serial", "--json",
            "--plot", str(plot), "--out", str(tmp_path / "out"), "--worst", "2"]  # fmt: skip
    code = main(argv)
    s = json.loads(capsys.readouterr().out)
    assert code == (0 if s["success_rate"] >= 0.99 else 1)  # --min-success 0.99 by default
    assert s["runs"] == 4 and 0.0 <= s["success_rate"] <= 1.0
    assert len(s["worst"]) == 2 and set(s["circle_diameter_m"]) >= {"p50", "p95", "max"}
    assert plot.stat().st_size > 10_000  # a real figure, not an empty file
    saved = json.loads((tmp_path / "out" / "montecarlo.json").read_text())
    assert len(saved["runs"]) == 4
    assert len((tmp_path / "out" / "runs.csv").read_text().splitlines()) == 5
    # the worst case's replay command, run, prints the same record
    replay = s["worst"][0]["replay"].split()[1:]
    assert main([*replay, "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["circle_m"] == s["worst"][0]["circle_m"]
    assert again["relative"] == s["worst"][0]["relative"]


def test_every_boundable_name_is_a_plant_parameter() -> None:
    assert set(BOUNDABLE) <= set(PAPER.as_dict())


@pytest.mark.parametrize(
    "items", [[], ["l=0.1"], ["all=0.4", "R=0.05"], ["all=0.3", "l=0", "mu_g=0.5"]]
)
def test_spread_options_round_trip_to_the_same_bounds(items: list[str]) -> None:
    # The replay command is built from Spread.options(): parsed again, it must give the
    # campaign's distribution exactly, or the replayed robot would be another one.
    spread = Spread(parse_bounds(items), tilt_deg=2.0)
    opts = spread.options()
    bounds = opts[opts.index("--bounds") + 1 : opts.index("--tilt-deg")] if items else []
    assert parse_bounds(bounds) == spread.bounds
    assert opts[-2:] == ["--tilt-deg", "2"]

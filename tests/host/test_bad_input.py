"""Bad input never gets a traceback: one line naming the option, exit status 2 (issue 18).

Every command of ``omburo --help`` is driven in-process through ``main(argv)`` with a table of
bad values per option type, and with a hypothesis strategy over such argv. All of these fail
while the arguments are parsed or checked, before any work starts, so the test is fast.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis_budget import examples

from omburo.host.cli import (
    BAUD_MAX,
    COMMAND_MODULES,
    DURATION_MAX_S,
    DURATION_MIN_S,
    SEED_MAX,
    build_parser,
    main,
)

# Bad values per option type: each is refused by the shared type (host/cli/__init__.py).
BAD_SEED = ["-1", "x", "1.5", str(SEED_MAX + 1), "nan", ""]
BAD_SECONDS = ["0.001", "1e308", "inf", "-inf", "nan", "-1", "0", "x"]
BAD_BAUD = ["999999999999", "0", "-9600", "x", "115200.5"]
BAD_COUNT = ["0", "-1", "x", "2.5"]
BAD_SCHEDULER = ["nonsense", "tcp://", "tcp://host", "http://host:8786", "host:99999"]


def _bad_output_file(tmp: Path) -> list[str]:
    return [str(tmp), str(tmp / "file" / "x"), ""]  # a folder; under a file; empty


def _bad_output_dir(tmp: Path) -> list[str]:
    return [str(tmp / "file"), str(tmp / "file" / "x"), ""]


def _bad_existing_file(tmp: Path) -> list[str]:
    return [str(tmp / "missing.toml"), str(tmp)]


# command prefix -> {option: kind}; a kind names a value list above (or a callable of tmp)
OPTIONS: dict[tuple[str, ...], dict[str, str]] = {
    ("plant", "incline"): {"--max-deg": "angle", "--step-deg": "step"},
    ("plant", "linearize"): {"--param": "param"},
    ("design",): {"--config": "existing_file", "--header": "output_file"},
    ("sim-hw", "--lockstep"): {
        "--seed": "simhw_seed",
        "--imu-baud": "baud",
        "--control": "control",
        "--hold-s": "hold",
    },
    ("sil", "station-keeping"): {"--seed": "seed", "--duration": "seconds"},
    # run's (and sil's) --plot takes a folder or a figure file (host/cli/run.py
    # plot_target): tests/host/test_first_hour.py
    ("run", "station-keeping"): {
        "--seed": "seed",
        "--duration": "seconds",
        "--log": "output_file",
        "--out": "output_dir",
        "--hold-s": "hold",
    },
    ("demo",): {"--seed": "seed", "--out": "output_dir", "--hold-s": "hold"},
    ("montecarlo", "--runs", "2"): {
        "--seed": "seed",
        "--duration": "seconds",
        "--workers": "count",
        "--plot": "output_file",
        "--out": "output_dir",
        "--replay": "index",
        "--circle-cm": "positive",
        "--imu-bias-deg": "non_negative",
    },
    ("montecarlo", "--executor", "dask"): {"--scheduler": "scheduler", "--runs": "count"},
    ("monitor", "/dev/null"): {"--baud": "baud", "--log": "output_file", "--duration": "positive"},
    ("faults",): {
        "--duration": "fault_seconds",
        "--seed": "seed",
        "--workers": "count",
        "--plot": "output_file",
        "--out": "output_dir",
        "--scheduler": "scheduler",
    },
    ("sketch", "build"): {"PATH": "existing_path", "--out": "output_dir"},
    ("fidelity", "--ablation", "none", "--experiments", "station-keeping"): {
        "--seed": "seed",
        "--workers": "count",
        "--plot": "output_dir",
        "--hold-s": "hold",
    },
    ("compare", "--experiments", "station-keeping"): {
        "--seed": "seed",
        "--duration": "seconds",
        "--out": "output_dir",
        "--elf": "existing_path",
        "--robot": "existing_path",
        "--hold-s": "hold",
    },
    ("identify", "--no-validation"): {
        "--seed": "seed",
        "--workers": "count",
        "--points": "count",
        "--write-bench-log": "output_file",
    },
    ("virtual-board",): {
        "--elf": "existing_file",
        "--robot": "existing_file",
        "--duration": "positive",
        "--eeprom": "output_file",
    },
    ("param", "list", "/dev/null"): {
        "--baud": "baud",
        "--timeout": "positive",
        "--write": "output_file",
    },
}


def bad_values(kind: str, tmp: Path) -> list[str]:
    """The table: every bad value of one option type."""
    fixed = {
        "seed": BAD_SEED,
        "simhw_seed": ["-1", "x", "nan"],  # sim-hw's own parser (sim_hw/runtime/cli.py)
        "seconds": BAD_SECONDS,
        "fault_seconds": ["2", "3", "inf", "nan", "1e308", "x"],
        "baud": BAD_BAUD,
        "count": BAD_COUNT,
        "index": ["-1", "x", "0.5"],
        "positive": ["0", "-1", "inf", "nan", "x"],
        "non_negative": ["-1", "inf", "nan", "x"],
        "angle": ["90", "-1", "nan", "inf", "x"],
        "step": ["0", "-5", "inf", "nan", "x"],
        "scheduler": BAD_SCHEDULER,
        "param": ["m_b", "m_b=x", "nosuch=1", "m_b=nan"],
        "hold": ["-1", "inf", "nan", "x", ""],  # a time >= 0 (sim_hw/runtime/cli.py hold_seconds)
    }
    if kind in fixed:
        return fixed[kind]
    return {
        "output_file": _bad_output_file,
        "output_dir": _bad_output_dir,
        "existing_file": _bad_existing_file,
        "existing_path": lambda t: [str(t / "missing.ino")],
        "control": lambda t: [str(t), str(t / "file")],  # not sockets: refused, untouched
    }[kind](tmp)


def argv_for(prefix: tuple[str, ...], option: str, value: str) -> list[str]:
    """``--option=value`` (so that values such as ``-1`` or an empty one stay values)."""
    if option == "PATH":  # a positional
        return [*prefix, value]
    if prefix[:2] == ("sketch", "build"):
        return [*prefix, "sketch-that-exists", f"{option}={value}"]
    return [*prefix, f"{option}={value}"]


@pytest.fixture
def tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    (tmp_path / "file").write_text("a file, not a folder\n")
    (tmp_path / "sketch-that-exists").mkdir()
    monkeypatch.chdir(tmp_path)  # relative defaults (out/, build/) land here, never in the tree
    return tmp_path


def assert_one_line_refusal(capsys: pytest.CaptureFixture[str], argv: list[str], rc: int) -> str:
    out, err = capsys.readouterr()
    assert rc == 2, (argv, rc, err)
    assert "Traceback" not in err, (argv, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, (argv, err)
    assert lines[0].startswith("omburo") or lines[0].startswith("sim-hw"), (argv, err)
    assert out == "", (argv, out)  # nothing half-done on stdout
    return lines[0]


def test_every_command_is_in_the_table() -> None:
    """``omburo --help``'s commands: each is driven below (a new command must join)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    listed = set(sub.choices)
    assert len(COMMAND_MODULES) == len(listed)
    assert {p[0] for p in OPTIONS} == listed


def test_the_parser_imports_no_design_or_solver_library() -> None:
    """Every omburo command builds the whole parser, so what a command module imports at its
    top every command pays: python-control with scipy.signal (the design) and scipy.optimize
    (the incline's static balance) cost about 1 s of CPU a process. They are imported where
    used; a command module that imports them at its top again fails here."""
    heavy = ["control", "scipy.signal", "scipy.optimize"]
    loaded = subprocess.check_output(
        [sys.executable, "-c", "import sys; from omburo.host.cli import build_parser; "
         f"build_parser(); print(sorted(set(sys.modules) & set({heavy!r})))"],
        text=True, timeout=120,
    )  # fmt: skip
    assert loaded.strip() == "[]", loaded


CASES = [
    (prefix, option, kind)
    for prefix, options in OPTIONS.items()
    for option, kind in options.items()
]


@pytest.mark.parametrize(("prefix", "option", "kind"), CASES)
def test_bad_value_one_line_naming_the_option(
    prefix: tuple[str, ...], option: str, kind: str, tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for value in bad_values(kind, tmp):
        argv = argv_for(prefix, option, value)
        line = assert_one_line_refusal(capsys, argv, main(argv))
        named = option if option != "PATH" else "sketch"
        # argparse names it "argument --x"; the checks after parsing name it "--x"
        assert named in line or (kind == "control" and "--control" in line), (argv, line)


def test_unknown_option_and_missing_argument(tmp: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["run"], ["run", "station-keeping", "--bogus"], ["nosuch"], ["sketch"],
                 ["plant"], ["monitor"], ["run", "station-keeping", "--seed"]):  # fmt: skip
        assert_one_line_refusal(capsys, argv, main(argv))


def test_semantic_refusals_name_their_option(tmp: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Checks made after parsing: the line names the option too."""
    cases = [
        (["montecarlo", "--runs", "2", "--resume"], "--resume"),
        (["montecarlo", "--runs", "2", "--scheduler", "tcp://h:1"], "--scheduler"),
        (["faults", "--resume"], "--resume"),
        (["design", "--write", "--check"], "--write"),
        (["monitor", str(tmp / "no-such-port")], "no-such-port"),
        (["faults", "--only", "nosuch"], "--only"),
        (["param", "get", str(tmp / "no-such-port"), "K1_TH1"], "no-such-port"),
        (["param", "get", "/dev/null", "NOSUCH"], "NOSUCH"),
        (["param", "set", "/dev/null", "CORR_MAX", "x"], "CORR_MAX"),
        (["param", "set", "/dev/null", "CORR_MAX"], "VALUE"),
        (["param", "load", "/dev/null", str(tmp / "file")], "file:1"),
    ]
    for argv, named in cases:
        line = assert_one_line_refusal(capsys, argv, main(argv))
        assert named in line, (argv, line)


def test_resume_of_another_campaign_is_refused(
    tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from omburo.host.campaigns.journal import Journal

    with Journal(tmp / "mc" / "runs.jsonl", {"command": "montecarlo", "seed": 9}, False):
        pass
    argv = ["montecarlo", "--runs", "2", "--out", str(tmp / "mc"), "--resume"]
    line = assert_one_line_refusal(capsys, argv, main(argv))
    assert "--resume" in line and "seed" in line


def test_a_folder_held_by_a_live_campaign_is_refused(
    tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from omburo.host.campaigns.journal import OutputLock

    with OutputLock(tmp / "busy"):  # this process holds it, as a running campaign would
        import os

        # a second campaign is another process: pretend the lock is the parent's (alive)
        (tmp / "busy" / ".omburo.lock").write_text(f"{os.getppid()}\n")
        for argv in (["montecarlo", "--runs", "2", "--out", str(tmp / "busy")],
                     ["faults", "--out", str(tmp / "busy")]):  # fmt: skip
            line = assert_one_line_refusal(capsys, argv, main(argv))
            assert "--out" in line and "process" in line


# ---- hypothesis: argv drawn over the commands, an option and a bad value of its type

_not_int = st.text(alphabet="0123456789.-+eEx_ ", min_size=1, max_size=8).filter(
    lambda s: not s.strip().lstrip("+-").isdigit()
)


def _bad_strategy(kind: str) -> st.SearchStrategy[str]:
    huge = st.floats(min_value=DURATION_MAX_S * 1.01, max_value=1e308).map(repr)
    non_finite = st.sampled_from(["inf", "-inf", "nan", "Infinity", "NaN"])
    strategies: dict[str, st.SearchStrategy[str]] = {
        "seed": st.one_of(
            st.integers(max_value=-1).map(str),
            st.integers(min_value=SEED_MAX + 1).map(str),
            _not_int,
        ),
        "seconds": st.one_of(
            st.floats(min_value=-1e308, max_value=DURATION_MIN_S, exclude_max=True).map(repr),
            huge,
            non_finite,
        ),
        "baud": st.one_of(
            st.integers(max_value=49).map(str),
            st.integers(min_value=BAUD_MAX + 1).map(str),
            _not_int,
        ),
        "count": st.one_of(st.integers(max_value=0).map(str), _not_int),
    }
    return strategies[kind]


_TYPED = [
    (prefix, option, kind)
    for prefix, options in OPTIONS.items()
    for option, kind in options.items()
    if kind in ("seed", "seconds", "baud", "count")
]


@settings(max_examples=examples(60), suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_bad_argv_is_one_line(
    data: st.DataObject, tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    prefix, option, kind = data.draw(st.sampled_from(_TYPED))
    value = data.draw(_bad_strategy(kind))
    argv = [*prefix, f"{option}={value}"]
    line = assert_one_line_refusal(capsys, argv, main(argv))
    assert option in line


def test_the_limits_have_their_reasons() -> None:
    # the shortest run holds a dozen 8 ms control steps; the longest is a day
    assert DURATION_MIN_S >= 12 * 0.008 and math.isfinite(DURATION_MAX_S)
    assert BAUD_MAX == 16_000_000 // 8  # ATmega2560 at 16 MHz, U2X: f_osc / 8


# ---- files, profiles and the Python API (issue 27): every number where it enters ----------

ROBOT = (Path(__file__).parents[2] / "robots" / "omburo.toml").read_text()
HUGE = "9" * 400  # a TOML integer no float holds
VAST = "9" * 5000  # beyond Python's int-to-str limit (4,300 digits): tomllib itself fails


def _robot_with(key: str, value: str) -> str:
    """robots/omburo.toml with one key's value replaced (the key's own line)."""
    lines = ROBOT.splitlines()
    at = next(i for i, ln in enumerate(lines) if ln.split("=")[0].strip() == key)
    lines[at] = f"{key} = {value}"
    return "\n".join(lines) + "\n"


ROBOT_CASES = [
    ("filter_fields", "[[1]]", "imu.filter_fields"),
    ("baud", HUGE, "servos.baud"),  # the first `baud` line is the servos'
    ("filter_rate_hz", HUGE, "imu.filter_rate_hz"),
    ("filter_rate_hz", "1e-300", "imu.filter_rate_hz"),
    ("filter_rate_hz", "0.002", "imu.filter_rate_hz"),  # decimation beyond MIP's u16
    ("baud", VAST, "not TOML"),
    ("servo_direction_pin", '"A²"', "servo_direction_pin"),
    ("servo_direction_pin", '"PG٣"', "servo_direction_pin"),  # a non-ASCII digit
    ("ids", "[1, 253]", "servos.ids"),
]


@pytest.mark.parametrize(("key", "value", "named"), ROBOT_CASES, ids=lambda v: str(v)[:20])
def test_a_bad_robot_file_is_one_line(
    key: str, value: str, named: str, tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Through ``python -m omburo.sim_hw.robot_file`` and ``load_robot`` (the Python API)."""
    from omburo.sim_hw.robot_file import RobotFileError, load_robot
    from omburo.sim_hw.robot_file import main as robot_main

    path = tmp / "robot.toml"
    path.write_text(_robot_with(key, value))
    assert robot_main([str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err and "Traceback" not in err, err
    with pytest.raises(RobotFileError, match=named.replace(".", r"\.")):
        load_robot(path)


def test_robot_files_that_are_no_text_or_too_big_are_one_line(tmp: Path) -> None:
    from omburo.sim_hw.robot_file import RobotFileError, load_robot

    (tmp / "latin1.toml").write_bytes(ROBOT.encode() + b"# caf\xe9\n")
    with pytest.raises(RobotFileError, match="not UTF-8"):
        load_robot(tmp / "latin1.toml")
    (tmp / "big.toml").write_text(ROBOT + "#" * (1 << 20))  # a comment of 1 MB
    with pytest.raises(RobotFileError, match="larger than"):
        load_robot(tmp / "big.toml")


SCENARIO_CASES = [
    ("duration_s = [1]", "duration_s"),
    ("duration_s = 0.0001", "duration_s"),  # the command line refuses < 0.1 s: so does a file
    (f"duration_s = {HUGE}", "duration_s"),
    ("push = 5", "push"),
    ("incline_deg = [1]", "incline_deg"),
    ("theta0_deg = [1e300, 0]", "theta0_deg"),
    ("theta0_deg = 1e300", "theta0_deg"),
    ('push = "0.1,1e300,1e300,0,0"', "push"),
    ("com_offset_mm = [1e9, 0]", "com_offset_mm"),
    ("name = 5", "name"),
]


@pytest.mark.parametrize(("text", "named"), SCENARIO_CASES, ids=lambda v: str(v)[:24])
def test_a_bad_scenario_file_is_one_line(
    text: str, named: str, tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp / "sc.toml"
    path.write_text(text + "\n")
    argv = ["run", "custom", "--target", "sil", "--scenario", str(path)]
    line = assert_one_line_refusal(capsys, argv, main(argv))
    assert named in line, line


def test_a_scenario_file_too_big_is_one_line(tmp: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp / "sc.toml"
    path.write_text("duration_s = 1\n" + "#" * (1 << 20))
    argv = ["run", "custom", "--target", "sil", "--scenario", str(path)]
    assert "larger than" in assert_one_line_refusal(capsys, argv, main(argv))


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["run", "custom", "--target", "sil", "--push", "0.1,1e300,1e300,0,0"], "push"),
        (["run", "custom", "--target", "sil", "--theta0-deg", "1e300,0"], "theta0"),
        (["run", "custom", "--target", "host", "--profile", "realistic,+battery*1e6"], "battery"),
        (["sim-hw", "--lockstep", "--profile", "realistic,+battery*1e6"], "battery"),
        (["sim-hw", "--lockstep", "--ids", "1,253"], "--ids"),
        (["sim-hw", "--lockstep", "--theta0-deg", "1e300,0"], "--theta0-deg"),
        (["plant", "linearize", "--param", "m_b=1e300"], "m_b"),
        (["plant", "linearize", "--param", f"m_b={HUGE}"], "m_b"),
    ],
    ids=lambda v: v[-1][:24] if isinstance(v, list) else v,
)
def test_nonsense_numbers_on_the_command_line_are_one_line(
    argv: list[str], named: str, tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = assert_one_line_refusal(capsys, argv, main(argv))
    assert named in line, line


@pytest.mark.parametrize(
    ("text", "named"),
    [(f"[battery]\nenabled = true\nscale = {HUGE}\n", "scale"),
     ("[battery]\nenabled = true\nscale = 1e6\n", "scale"),
     (f"[battery]\nenabled = true\nscale = {VAST}\n", "not TOML"),
     ('[battery]\nenabled = true\nscale = "2"\n', "scale")],
    ids=["400 digits", "1e6", "5000 digits", "a string"],
)  # fmt: skip
def test_a_bad_profile_file_is_one_line(
    text: str, named: str, tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp / "prof.toml"
    path.write_text(text)
    argv = ["run", "custom", "--target", "host", "--profile", str(path)]
    line = assert_one_line_refusal(capsys, argv, main(argv))
    assert named in line, line


def test_the_python_api_checks_the_same_numbers() -> None:
    """Where the numbers enter from Python: the same refusals, each naming its key."""
    from omburo.host.experiments.runner import custom_scenario
    from omburo.sim_hw.devices.engine import Push
    from omburo.sim_hw.plant.params import PAPER
    from omburo.sim_hw.profile import Profile, Setting

    cases = [
        (lambda: custom_scenario({"theta0_deg": [1e300, 0]}), "theta0_deg"),
        (lambda: custom_scenario({"duration_s": 10**400}), "duration_s"),
        (lambda: custom_scenario({"push": [[0.1, 0.1, 1e300, 0, 0]]}), "push"),
        (lambda: Push(0.1, 0.1, (1e300, 0.0, 0.0)), "push"),
        (lambda: Setting(True, 1e6), "scale"),
        (lambda: Setting(True, 10**400), "scale"),
        (lambda: Profile.named("realistic,+battery*1e6"), "battery"),
        (lambda: PAPER.with_changes(m_b=1e300), "m_b"),
    ]
    for make, named in cases:
        with pytest.raises(ValueError, match=named):
            make()

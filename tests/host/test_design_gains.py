"""Gain design (host/design/gains.py): generated header in sync, JSON content, refusals."""

from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from omburo.host.cli import main
from omburo.host.design import gains as gd

FILE = gd.default_toml_dict()
# The torque design of host/gains.toml (motor.mode replaced, as host/design/variant.py builds
# it): the LQR, H, PI and refusal tests below are of that design, whichever mode the file
# chooses (the wheel mode's take the [wheel] gains as given: test_wheel_mode_*).
BASE = {**FILE, "motor": {**FILE["motor"], "mode": "torque"}}
DESIGN = gd.design(gd.inputs_from_dict(BASE))
FILE_DESIGN = gd.design(gd.load_inputs())  # what firmware/core/gains_generated.h holds


def changed(section: str, key: str, value: object) -> dict:
    d = copy.deepcopy(BASE)
    d[section][key] = value
    return d


def manual_pi(kp: list[float], ki: list[float]) -> dict:
    d = changed("pi", "method", "manual")
    d["pi"]["kp"], d["pi"]["ki"] = kp, ki
    return d


def test_committed_header_matches_the_design() -> None:
    # gains_generated.h is generated: it must be exactly what the design produces now
    header = gd.render_header(FILE_DESIGN)
    assert gd.HEADER_PATH.read_text() == header, "run `omburo design --write`"


def test_cli_check_and_write(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "g.h"
    assert main(["design", "--header", str(target), "--check"]) == 1  # missing: differs
    assert "(differs from the design)" in capsys.readouterr().out
    assert main(["design", "--header", str(target), "--write"]) == 0
    assert target.read_text() == gd.render_header(FILE_DESIGN)
    assert main(["design", "--header", str(target), "--check"]) == 0
    # a successful check says so on its last line (it was silent: only the path)
    assert capsys.readouterr().out.splitlines()[-1].endswith("(matches the design)")
    target.write_text(re.sub(r"OMB_GAIN_FRAC \d+", "OMB_GAIN_FRAC 99", target.read_text()))
    assert main(["design", "--header", str(target), "--check"]) == 1
    assert "(differs from the design)" in capsys.readouterr().out
    # --mode: the same file's design for the given actuation mode (host/design/variant.py)
    assert main(["design", "--mode", "torque", "--header", str(target), "--write"]) == 0
    assert target.read_text() == gd.render_header(DESIGN)


def test_json_output() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "omburo.host.cli", "design", "--json"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    doc = json.loads(out)
    for key in (
        "K",
        "H",
        "K_discrete",
        "H_discrete",
        "eig_closed_loop_continuous",
        "eig_closed_loop_discrete",
        "gain_quantization_error",
    ):
        assert key in doc
    assert np.array(doc["K"]).shape == (2, 6)
    assert np.array(doc["gain_quantization_error"]).shape == (2, 8)


def test_lqr_gains_are_optimal_and_stabilizing() -> None:
    A, B, Q, R = DESIGN.A, DESIGN.B, DESIGN.inputs.Q, DESIGN.inputs.R
    # continuous: A - B K Hurwitz; discrete: A_d - B_d K_d inside the unit circle
    assert np.max(np.linalg.eigvals(A - B @ DESIGN.K).real) < 0
    assert np.max(np.abs(np.linalg.eigvals(DESIGN.Ad - DESIGN.Bd @ DESIGN.K_discrete))) < 1
    # pi.method = "lqr": the gains satisfy the DARE's optimality condition
    # K = (R + B'PB)^-1 B'PA of the plant augmented with the PI's states (position error
    # and its integral), and kp, ki are the exact image of that law in the core's terms:
    # the core's sampled loop has the augmented LQR's closed-loop eigenvalues.
    import scipy.linalg

    assert DESIGN.inputs.pi_method == "lqr"
    Az, Bz = gd.augmented(DESIGN.inputs, A, B)
    L = np.array([DESIGN.inputs.plant.R, DESIGN.inputs.plant.r])
    Qz = np.diag(
        [*np.diag(Q), *(np.array(DESIGN.inputs.q_position) * L**2), *DESIGN.inputs.q_integral]
    )
    P = scipy.linalg.solve_discrete_are(Az, Bz, Qz, R)
    Kz = np.linalg.solve(R + Bz.T @ P @ Bz, Bz.T @ P @ Az)
    assert np.allclose(Kz[:, :6], DESIGN.K_discrete, rtol=1e-6, atol=1e-9)
    want = np.sort_complex(np.linalg.eigvals(Az - Bz @ Kz))
    got = np.sort_complex(DESIGN.eig_pi_discrete)
    assert np.allclose(got, want, atol=1e-9)


def test_gains_are_stable_with_the_firmwares_timing() -> None:
    # the lifted sampled loop with stale encoders and a lagging IMU (design.py); with
    # ideal sensors it reduces to the plain sampled loop: the two radii must then agree
    assert DESIGN.rho_timing < 1.0
    A, B = DESIGN.A, DESIGN.B
    kp, ki = np.array(DESIGN.pi_gains["kp"]), np.array(DESIGN.pi_gains["ki"])
    ideal = gd.timing_spectral_radius(DESIGN.inputs, A, B, DESIGN.K_used, kp, ki, 0.0, 0.0)
    assert ideal == pytest.approx(float(np.max(np.abs(DESIGN.eig_pi_discrete))), abs=1e-9)


def test_h_gives_unit_steady_state_tracking() -> None:
    # eq. (11): continuous loop, y_ss = C (BK - A)^-1 B H r = r
    A, B, K, H = DESIGN.A, DESIGN.B, DESIGN.K, DESIGN.H
    assert np.allclose(gd.C_OUT @ np.linalg.solve(B @ K - A, B @ H), np.eye(2), atol=1e-9)
    # sampled loop: iterate x+ = (Ad - Bd Kd) x + Bd Hd r from 0 and read y at the end
    Ad, Bd, Kd, Hd = DESIGN.Ad, DESIGN.Bd, DESIGN.K_discrete, DESIGN.H_discrete
    r = np.array([2.0, -5.0])
    x = np.zeros(6)
    for _ in range(3000):
        x = (Ad - Bd @ Kd) @ x + Bd @ Hd @ r
    assert np.allclose(gd.C_OUT @ x, r, rtol=1e-6)


def test_peak_torque_within_the_mx64() -> None:
    # released from 3 degrees in both axes the motors stay inside the stall torque
    assert max(DESIGN.peak_torque_Nm) < gd.MX64.stall_torque_Nm


def test_quantized_gains_close_to_design() -> None:
    G = np.hstack([-DESIGN.K_used, DESIGN.H_used])
    # int16 at 2^11 per column LSB: the smallest gain used is ~600 LSB, so < 0.1 % each
    assert np.allclose(DESIGN.gain_si(), G, rtol=2e-3, atol=0)


@pytest.mark.parametrize(
    ("doc", "words"),
    [
        (changed("lqr", "q", [400, -1, 4, 4, 0.04, 0.01]), "positive semi-definite"),
        (changed("lqr", "r", [1.0, 0.0]), "positive definite"),
        (changed("lqr", "r", [[1.0, 0.5], [0.2, 1.0]]), "symmetric"),
        (changed("format", "gain_frac", 16), "does not fit int16"),
        (changed("format", "pi_i_frac", 8), "quantizes to zero"),
        (manual_pi([-1.0, 1.0], [0.3, 0.3]), "destabilize"),
        (manual_pi([3.0, 1.0], [0.3, 0.3]), "destabilize"),
        (changed("pi", "method", "pole-placement"), "pi.method"),
        (changed("design", "method", "continuous"), "needs design.method = 'discrete'"),
        # stable with ideal sensors, not with encoders 7.5 ms old and the IMU's 5 ms lag
        (changed("lqr", "q", [400, 400, 4, 4, 0.04, 0.01]), "firmware's timing"),
        (changed("motor", "torque_limit_units", 2000), "1..1023"),
        (changed("design", "method", "magic"), "discrete"),
        (changed("motor", "dir", [1, 0]), "+1 or -1"),
    ],
)
def test_bad_inputs_refused(doc: dict, words: str, tmp_path: Path) -> None:
    before = gd.HEADER_PATH.read_text()
    with pytest.raises(ValueError, match=words.replace("+", r"\+")):
        gd.design(gd.inputs_from_dict(doc))
    assert gd.HEADER_PATH.read_text() == before  # nothing written


def test_uncontrollable_pair_refused() -> None:
    A, B = gd.state_space(DESIGN.inputs.plant)
    B2 = B.copy()
    B2[:, 1] = 0.0  # the roll axis loses its actuator: its unstable mode cannot be moved
    with pytest.raises(ValueError, match="not controllable"):
        gd.check_controllable(A, B2, "plant")
    gd.check_controllable(A, B, "plant")  # the real pair passes


def test_cli_refusal_exit_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    text = gd.DEFAULT_TOML.read_text()
    text, n = re.subn(r"^r = \[[^\]]*\]", "r = [0.1111, -4.0]", text, flags=re.MULTILINE)
    assert n == 1  # the edit must hit the file's R, or this test would test nothing
    bad.write_text(text)
    target = tmp_path / "g.h"
    assert main(["design", "--config", str(bad), "--header", str(target), "--write"]) == 2
    assert "positive definite" in capsys.readouterr().err
    assert not target.exists()


# ------------------------------------------------------------------ numerics by their libraries
def test_sample_system_equals_the_block_exponential() -> None:
    """zoh (python-control's sample_system) is the matrix exponential of [[A, B], [0, 0]] dt."""
    import scipy.linalg

    A, B = gd.state_space(DESIGN.inputs.plant)
    dt = DESIGN.inputs.dt
    M = np.zeros((8, 8))
    M[:6, :6], M[:6, 6:] = A, B
    E = scipy.linalg.expm(M * dt)
    Ad, Bd = gd.zoh(A, B, dt)
    # both are expm of the same matrix: agreement to rounding (entries are O(1..100))
    assert np.allclose(Ad, E[:6, :6], rtol=1e-13, atol=1e-13)
    assert np.allclose(Bd, E[:6, 6:], rtol=1e-13, atol=1e-13)


def test_integral_action_equals_dlqr_on_the_augmented_plant() -> None:
    """control.dlqr(..., integral_action=C) is dlqr on the hand-built 10-state plant."""
    import control

    inputs = DESIGN.inputs
    A, B = gd.state_space(inputs.plant)
    K6, kp, ki, _ = gd.pi_by_lqr(inputs, A, B)
    Az, Bz = gd.augmented(inputs, A, B)
    L = np.array([inputs.plant.R, inputs.plant.r])
    q = np.concatenate(
        [np.diag(inputs.Q), np.array(inputs.q_position) * L**2, np.array(inputs.q_integral)]
    )
    Kz, _, _ = control.dlqr(Az, Bz, np.diag(q), inputs.R)
    # the same Riccati equation solved twice: equal to solver precision
    assert np.allclose(K6, Kz[:, :6], rtol=1e-9, atol=1e-12)
    k_theta = np.array([Kz[0, 0], Kz[1, 1]])
    ki_hand = -np.diag(Kz[:, 8:10]) / k_theta
    assert np.allclose(ki, ki_hand, rtol=1e-9)
    assert np.allclose(kp, np.diag(Kz[:, 6:8]) / (k_theta * L) - ki_hand * inputs.dt, rtol=1e-9)
    assert np.allclose(DESIGN.K_discrete, K6, rtol=0, atol=0)


# ------------------------------------------------------------------ gains.toml is checked
@pytest.mark.parametrize(
    ("mutate", "words"),
    [
        (lambda d: d.__setitem__("lqrr", {}), r"\[lqrr\]: unknown section"),
        (lambda d: d["lqr"].__setitem__("qq", [1.0]), r"lqr\.qq: unknown key"),
        (lambda d: d["supervisor"].__setitem__("fall_limit_deg", 230.0), "fall_limit_deg"),
        (lambda d: d["supervisor"].__setitem__("fall_limit_deg", 0.0), "fall_limit_deg"),
        (lambda d: d["supervisor"].__setitem__("imu_stale_periods", 2.5), "need an integer"),
        (lambda d: d["supervisor"].__setitem__("enc_stale_periods", True), "need an integer"),
        (lambda d: d["motor"].__setitem__("speed_from_servo", 1), "true or false"),
        (lambda d: d["design"].__setitem__("rate_hz", "125"), "need a finite number"),
        (lambda d: d["design"].__setitem__("rate_hz", 5000.0), r"design\.rate_hz"),
        (lambda d: d["lqr"].__setitem__("q", [1.0, "a", 1, 1, 1, 1]), r"lqr\.q: need 6"),
        (lambda d: d["lqr"].__setitem__("r", [1.0]), r"lqr\.r: need 2"),
        (lambda d: d["trapezoid"].__setitem__("vel_max", [0.5]), r"trapezoid\.vel_max"),
        (lambda d: d["trapezoid"].__setitem__("acc_max", [0.5, -1]), r"acc_max\[1\]"),
        (lambda d: d["pi"].__setitem__("corr_max_deg", 30.0), "below supervisor.fall_limit"),
        (lambda d: d["plant"].__setitem__("mass", 3.0), r"plant\.mass: unknown"),
        (lambda d: d["supervisor"].pop("fall_limit_deg"), r"fall_limit_deg: missing"),
        (lambda d: d.__setitem__("motor", 3), r"\[motor\]: must be a table"),
    ],
)
def test_toml_keys_types_and_ranges_checked(mutate: object, words: str) -> None:
    doc = copy.deepcopy(BASE)
    mutate(doc)  # type: ignore[operator]
    with pytest.raises(ValueError, match=words):
        gd.inputs_from_dict(doc)


def test_cli_names_the_refused_key(tmp_path: Path) -> None:
    """One line naming the key, exit 2, no traceback, nothing written."""
    base = gd.DEFAULT_TOML.read_text()
    edits = [
        (base + "\n[lqrr]\nq = [1.0]\n", "[lqrr]"),
        (base.replace("q = [400.0", "qq = [1.0]\nq = [400.0", 1), "lqr.qq"),
        (base.replace("fall_limit_deg = 25.0", "fall_limit_deg = 230.0", 1), "fall_limit_deg"),
        (base + "\n[design\n", "not valid TOML"),
    ]
    target = tmp_path / "g.h"
    for i, (text, words) in enumerate(edits):
        bad = tmp_path / f"bad{i}.toml"
        bad.write_text(text)
        done = subprocess.run(
            [sys.executable, "-m", "omburo.host.cli", "design", "--config", str(bad),
             "--header", str(target), "--write"],
            capture_output=True, text=True,
        )  # fmt: skip
        assert done.returncode == 2, (words, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0] and "Traceback" not in done.stderr
        assert not target.exists()
    missing = subprocess.run(
        [sys.executable, "-m", "omburo.host.cli", "design", "--config", str(tmp_path / "no")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert missing.returncode == 2 and "--config" in missing.stderr


def test_cli_refuses_a_header_path_it_cannot_write(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["design", "--header", str(tmp_path), "--write"]) == 2
    assert "--header" in capsys.readouterr().err
    assert main(["design", "--header", str(tmp_path / "no" / "g.h"), "--check"]) == 2
    assert "--header" in capsys.readouterr().err


WHEEL = changed("motor", "mode", "wheel")


def test_wheel_mode_design_follows_the_file() -> None:
    """motor.mode = 'wheel': the speed-commanded plant, the [wheel] section's gains (per
    axis, four a row), its own frac bits and limits, the Moving Speed conversion, and the
    flag the firmware and the host build read."""
    d = gd.design(gd.inputs_from_dict(WHEEL))
    w = WHEEL["wheel"]
    assert np.allclose(d.K_used[0, [0, 2, 4]], w["k_x"])
    assert np.allclose(d.K_used[1, [1, 3, 5]], w["k_y"])
    # each row keeps its own axis only: theta, dtheta, dphi, psidot (the cycle budget)
    assert [sum(g != 0 for g in row) for row in d.gain_int] == [4, 4]
    assert d.rho_timing < 1.0  # the loop lifted with the firmware's timing
    header = gd.render_header(d)
    assert "#define OMB_ACTUATION_WHEEL 1" in header
    assert f"#define OMB_GAIN_FRAC {w['gain_frac']}" in header
    # Moving Speed words: Q5.10 rad/s over 0.114 rpm (0.01194 rad/s) per unit
    c = d.consts
    assert c["TAU_MUL"] / 2 ** c["TAU_SHIFT"] == pytest.approx(2**-10 / 0.011938, rel=1e-3)
    # the torque design's file gives the torque flag
    assert "#define OMB_ACTUATION_WHEEL 0" in gd.render_header(
        gd.design(gd.inputs_from_dict(changed("motor", "mode", "torque")))
    )


def test_wheel_mode_refuses_gains_the_firmwares_timing_destabilizes() -> None:
    # a wheel-speed gain of 6 rad/s per rad/s, read 7.5 ms late, diverges (docs/controller.md)
    doc = copy.deepcopy(WHEEL)
    doc["wheel"]["k_x"] = [-50.0, -4.5, -6.0]
    with pytest.raises(ValueError, match="firmware's timing"):
        gd.design(gd.inputs_from_dict(doc))
    doc = copy.deepcopy(WHEEL)
    del doc["wheel"]["kp"]
    with pytest.raises(ValueError, match=r"wheel\.kp: missing"):
        gd.inputs_from_dict(doc)

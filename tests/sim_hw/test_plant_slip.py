"""The wheel's slip as motion ("wheel_slip"; sim_hw/plant/omniwheel.py, csrc/omniwheel.c):
the contact slides past mu_s N, Coulomb friction while it does, re-sticks, and leaves the
no-slip model untouched when nothing slides."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import sympy as sp

from omburo.sim_hw.plant.derivation import INCLINE_NAMES, PARAM_NAMES, derive, derive_slip
from omburo.sim_hw.plant.dynamics import Incline, Plant, initial_state
from omburo.sim_hw.plant.omniwheel import GROUND_FRICTION, KINETIC_RATIO, Omniwheel, WheelSlip
from omburo.sim_hw.plant.params import PAPER
from omburo.sim_hw.profile import IMPERFECTIONS, Profile

FRICTIONLESS = PAPER.with_changes(mu_g=0.0, mu_1=0.0, mu_2=0.0)
SLIP = Omniwheel(slip=WheelSlip(enabled=True))


def _slip_plant(params=PAPER, scale: float = 1.0, **kw) -> Plant:
    return Plant(params, omniwheel=Omniwheel(slip=WheelSlip(enabled=True, scale=scale)), **kw)


def test_below_the_threshold_the_trajectory_is_the_no_slip_one_bit_for_bit() -> None:
    # a tilt, a moderate wheel and roller torque and a push, open loop for 0.4 s (the body
    # falls slowly): the friction needed stays inside mu_s N (checked), so every step must
    # take the no-slip path exactly
    plain, slip = Plant(PAPER), _slip_plant()
    a, b = initial_state(0.05, -0.03), initial_state(0.05, -0.03)
    for k in range(400):
        u = (0.3 * math.sin(k / 20.0), 0.05)
        f = (2.0, -1.0, 0.0) if 100 <= k < 200 else None
        ra = plain.advance(a, u, 0.001, f_body=f)
        rb = slip.advance(b, u, 0.001, f_body=f)
        assert rb.max_friction_ratio < GROUND_FRICTION and not rb.slipped
        assert ra == rb
    assert a.tobytes() == b.tobytes()
    assert slip.slid_distance() is None and slip.wheel_xy(b) == plain.wheel_xy(a)


def test_a_torque_step_past_mu_n_spins_the_wheel_faster_than_the_robot_moves() -> None:
    # 5 N m on the wheel needs a ratio of 1.5 (> 0.6): the contact slides while the torque
    # lasts, backwards (the rim outruns the ground), then sticks again once it is off
    plant = _slip_plant()
    state = initial_state()
    slid_during, speeds = [], []
    for k in range(60):
        u = (5.0, 0.0) if k < 10 else (0.0, 0.0)
        rep = plant.advance(state, u, 0.001)
        slid_during.append(rep.slipped)
        speeds.append(rep.max_slip_speed_m_s)
        if k == 9:
            x0 = plant.wheel_xy(state)[0]
            rim = PAPER.R * (state[4] + state[6])  # R dpsi1: the rolling speed
            sd = plant.slip_state["sd"][0]
            assert sd < -0.3  # the contact slides backwards at > 0.3 m/s
            assert rim > 0 and rim + sd < rim  # the hub moves at rim + sd, slower
    assert all(slid_during[:10]) and max(speeds) > 0.3
    restick = slid_during.index(False)
    assert 10 < restick < 40  # re-sticks within 30 ms of the torque going
    assert not any(slid_during[restick:])
    assert plant.slip_state["sd"] == (0.0, 0.0) and not plant.slip_state["sliding"]
    # after re-sticking the position is rolling plus the slid distance, and it rolls on
    s = plant.slid_distance()
    assert s is not None and s[0] < 0
    x, _ = plant.wheel_xy(state)
    assert x == pytest.approx(PAPER.R * (state[0] + state[2]) + s[0], abs=1e-15)
    assert x > x0


def test_the_energy_lost_while_sliding_is_the_friction_work() -> None:
    # no viscous terms, no torque: a robot translating at 0.3 m/s with its wheel still is a
    # contact sliding at 0.3 m/s; only Coulomb friction takes energy out until it sticks.
    # measured: the balance closes to 1e-15 J of the 0.011 J taken in 9 ms; 1e-6 J leaves room
    # for other libms while a wrong sign or a missing N term is off by O(1e-2) J.
    plant = _slip_plant(FRICTIONLESS)
    state = initial_state()
    state[4] = 0.0
    plant.set_slip((0.3, 0.0))
    e0 = plant.slip_energy(state)
    last = None
    for _ in range(200):
        prev = plant.slip_state
        rep = plant.advance(state, (0.0, 0.0), 0.001)
        if not plant.slip_state["sliding"]:
            break
        last = (plant.slip_energy(state), plant.slip_state["work"])
        assert rep.slipped and prev["sd"][0] > plant.slip_state["sd"][0] > 0.0
    assert last is not None and not plant.slip_state["sliding"]
    e1, work = last
    assert work > 0.005
    assert e0 - e1 == pytest.approx(work, abs=1e-6)
    # Coulomb: the work is mu_k N times the slid distance (N = weight, upright, at rest)
    mu_k = GROUND_FRICTION * KINETIC_RATIO
    assert work == pytest.approx(mu_k * PAPER.m * PAPER.g * plant.slip_state["s"][0], rel=2e-2)


def test_a_low_mu_floor_slides_where_the_default_does_not() -> None:
    # 1 N m on the wheel needs a ratio of ~0.3: rolls at mu_s = 0.6, slides at 0.12
    for scale, slides in ((1.0, False), (0.2, True)):
        plant = _slip_plant(scale=scale)
        state = initial_state()
        rep = plant.advance(state, (1.0, 0.0), 0.01)
        assert rep.slipped is slides


def _c_args(s, params, incline, state, f):
    values = [*state[:4], *state[4:], *f, *(getattr(params, n) for n in PARAM_NAMES)]
    return [*values, incline.gamma, incline.beta]


@pytest.mark.slow
def test_c_slip_terms_and_a_sliding_step_match_the_python_reference() -> None:
    """The generated C (plant_slip_terms) against the sympy expressions, and a sliding step
    of the C against a numpy RK4 of the same law from those expressions (the reference).

    Both evaluate the same expressions in double precision in another order: 1e-10
    relative; the step over 1 ms of a 12-state RK4 agrees to ~1e-12, 1e-9 is asserted."""
    from omburo.sim_hw._plant import ffi, lib

    dv, sv = derive(), derive_slip()
    s = dv.s
    args = [*s.q, *s.qd, *s.f_body, *(s.p[n] for n in (*PARAM_NAMES, *INCLINE_NAMES))]
    exprs = [*sv.Mqs, *sv.Mss, *sv.rhs_s, sv.normal0, *sv.normal_q]
    terms_f = sp.lambdify(args, exprs, "math")
    rng = np.random.default_rng(3)
    for _ in range(10):
        incline = Incline(rng.uniform(0, 0.3), rng.uniform(-math.pi, math.pi))
        plant = Plant(PAPER, incline, omniwheel=SLIP)
        state = rng.uniform(-1.0, 1.0, 8)
        f = rng.uniform(-5, 5, 3)
        want = np.array(terms_f(*_c_args(s, PAPER, incline, state, f)), dtype=float)
        q = ffi.new("double[4]", list(state[:4]))
        qd = ffi.new("double[4]", list(state[4:]))
        fb = ffi.new("double[3]", list(f))
        mqs, mss, rs, nrm = (ffi.new(f"double[{n}]") for n in (8, 4, 2, 5))
        lib.plant_slip_terms(plant.c_params, q, qd, fb, mqs, mss, rs, nrm)
        got = np.array([*mqs, *mss, *rs, *nrm])
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)

    # the reference sliding step: [qdd, sdd] from M, rhs (the C plant's, checked against
    # sympy in test_plant.py) and the slip terms, friction mu_k N dir with dir held per
    # sub-step, 10 RK4 sub-steps
    plant = Plant(FRICTIONLESS, omniwheel=SLIP)
    mu_k = plant.c_params.slip_mu_k
    x0 = initial_state(0.1, -0.05, 0.2, 0.1)
    plant.set_slip((0.25, -0.1))

    def acc(y: np.ndarray, direction: np.ndarray) -> np.ndarray:
        q8 = np.concatenate([y[:4], y[6:10]])
        M = plant.mass_matrix(q8[:4])
        rhs = plant.rhs(q8, (0.0, 0.0))
        t = np.array(terms_f(*_c_args(s, FRICTIONLESS, Incline(), q8, (0, 0, 0))), dtype=float)
        Mqs, Mss = t[:8].reshape(4, 2), t[8:12].reshape(2, 2)
        rhs_s, n0, nq = t[12:14], t[14], t[15:]
        A = np.block([[M, Mqs], [Mqs.T - mu_k * np.outer(direction, nq), Mss]])
        b = np.concatenate([rhs, rhs_s + mu_k * n0 * direction])
        a = np.linalg.solve(A, b)
        return np.concatenate([y[6:12], a])

    y = np.concatenate([x0[:4], [0.0, 0.0], x0[4:], [0.25, -0.1]])
    h = 1e-4
    for _ in range(10):
        d = -y[10:12] / np.hypot(*y[10:12])
        k1 = acc(y, d)
        k2 = acc(y + 0.5 * h * k1, d)
        k3 = acc(y + 0.5 * h * k2, d)
        k4 = acc(y + h * k3, d)
        y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    state = x0.copy()
    rep = plant.advance(state, (0.0, 0.0), 0.001)
    assert rep.slipped and plant.slip_state["sliding"]
    np.testing.assert_allclose(state, np.concatenate([y[:4], y[6:10]]), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(plant.slip_state["sd"], y[10:12], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(plant.slip_state["s"], y[4:6], rtol=1e-9, atol=1e-15)


def test_the_stuck_rows_are_the_no_slip_contact_force() -> None:
    # with sdd = 0 the s rows give the force the rolling constraint needs: the C's
    # plant_contact_force (x, y) and its normal force, at a random moving state
    from omburo.sim_hw._plant import ffi, lib

    plant = Plant(PAPER, Incline(0.1, 0.4), omniwheel=SLIP)
    state = np.array([0.2, -0.1, 0.3, 0.5, 0.4, -0.6, 1.0, 2.0])
    u, f = (0.4, -0.1), (1.0, 2.0, -3.0)
    qdd = plant.accelerations(state, u, f)
    force = plant.contact_force(state, u, f)
    q = ffi.new("double[4]", list(state[:4]))
    qd = ffi.new("double[4]", list(state[4:]))
    fb = ffi.new("double[3]", list(f))
    mqs, mss, rs, nrm = (ffi.new(f"double[{n}]") for n in (8, 4, 2, 5))
    lib.plant_slip_terms(plant.c_params, q, qd, fb, mqs, mss, rs, nrm)
    Mqs = np.array(list(mqs)).reshape(4, 2)
    need = Mqs.T @ qdd - np.array(list(rs))
    normal = nrm[0] + float(np.dot(list(nrm)[1:], qdd))
    np.testing.assert_allclose([*need, normal], force, rtol=1e-12, atol=1e-12)


def test_wheel_slip_is_a_named_imperfection_in_realistic() -> None:
    assert "wheel_slip" in IMPERFECTIONS
    real = Profile.realistic().to_dict()["imperfections"]["wheel_slip"]
    assert real["enabled"] and real["values"]["kinetic_ratio"] == KINETIC_RATIO
    half = Profile.named("ideal,+wheel_slip*0.5").to_dict()["imperfections"]["wheel_slip"]
    assert half["values"]["scale"] == 0.5
    assert WheelSlip(enabled=True, scale=0.5).coefficients(0.6) == pytest.approx((0.3, 0.24))
    for bad in ({"scale": 0.0}, {"kinetic_ratio": 1.5}):
        with pytest.raises(ValueError, match="wheel_slip"):
            WheelSlip(**bad)
    with pytest.raises(ValueError, match="wheel_slip"):
        Plant(PAPER).set_slip((0.1, 0.0))


@pytest.mark.slow
def test_station_keeping_on_a_low_mu_floor_slides_where_the_encoders_cannot_see(tmp_path) -> None:
    # the firmware on the realistic robot, 4 s: on the default floor the contact never slides
    # (the log's position is the rolled one, R psi1 and r psi2, to the CSV's 9 digits); on
    # mu_s = 0.06 the contact slides (measured: 2.4 s of it, the position departing up to
    # 9.8 cm from the rolled one, which is all the firmware's encoders measure) and the
    # balance works harder (max tilt 6.7 deg against 4.4), without falling
    out = {}
    for spec in ("realistic", "realistic,+wheel_slip*0.1"):
        log = tmp_path / "run.csv"
        cmd = [sys.executable, "-m", "omburo.host.cli", "run", "station-keeping", "--json",
               "--target", "host", "--duration", "4", "--profile", spec]  # fmt: skip
        cmd += ["--log", str(log)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        data = json.loads(proc.stdout)
        rows = list(csv.DictReader(log.open()))
        slid = max(
            math.hypot(
                float(r["x_m"]) - PAPER.R * (float(r["theta1_rad"]) + float(r["phi1_rad"])),
                float(r["y_m"]) - PAPER.r * (float(r["theta2_rad"]) + float(r["phi2_rad"])),
            )
            for r in rows
        )
        out[spec] = (data.get("metrics", data), slid)
    (base, base_slid), (low, low_slid) = out["realistic"], out["realistic,+wheel_slip*0.1"]
    assert base["slip_time_s"] == 0.0 and base_slid < 1e-8
    assert low["slip_time_s"] > 0.5 and low_slid > 0.01
    assert not low["fell"] and low["max_tilt_deg"] > base["max_tilt_deg"]


def test_a_fallen_robot_stops_sliding_but_keeps_what_it_slid() -> None:
    plant = _slip_plant()
    plant.set_slip((0.2, -0.1), s=(0.01, 0.02))
    plant.stop_sliding()
    assert plant.slip_state == {"sliding": False, "s": (0.01, 0.02), "sd": (0.0, 0.0),
                                "work": 0.0}  # fmt: skip
    Plant(PAPER).stop_sliding()  # no slip modelled: nothing to stop

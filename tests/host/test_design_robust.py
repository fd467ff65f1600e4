"""The wheel-mode robust check (host/design/robust.py): its model and lifting agree with the
design's own where they overlap, and the servo's speed filter and uncertain values change
the loop as they must."""

from __future__ import annotations

import numpy as np
import pytest

from omburo.host.design import robust
from omburo.host.design.checks import timing_spectral_radius
from omburo.host.design.inputs import default_toml_dict, inputs_from_dict
from omburo.host.design.model import WheelServo, speed_commanded
from omburo.sim_hw.plant.params import PlantParams

# the [wheel] gains as committed before this module (docs/controller.md, "Actuation mode")
OLD = robust.WheelGains((-50.0, -4.5, -2.0), (-71.6, -4.55, -0.337), (0.5, 0.6), (0.2, 0.3))


def _wheel_inputs():
    doc = default_toml_dict()
    doc["motor"]["mode"] = "wheel"
    return inputs_from_dict(doc)


def test_without_a_filter_the_model_is_the_designs_speed_commanded_plant() -> None:
    """T_f = 0 must give model.speed_commanded's (A, B) (same servo law, same Jacobians):
    a sign or a missing back-EMF term in servo_loop_model changes entries by O(1) to O(100),
    the tolerance is float round-off on entries up to ~1e3."""
    p = PlantParams()
    A6, B6 = speed_commanded(p, WheelServo())
    A, B, _, _ = robust.servo_loop_model(p, robust.ServoCase(speed_filter_s=0.0))
    assert np.allclose(A[:6, :6], A6, rtol=0, atol=1e-9)
    assert np.allclose(B[:6], B6, rtol=0, atol=1e-9)


def test_the_lifted_loop_has_timing_spectral_radius_without_a_filter() -> None:
    """The lifting by matrix products must equal checks.timing_spectral_radius's column by
    column simulation of the same loop (both exact for the linear map: 1e-9 is round-off;
    a wrong read time of one substep moves the radius by ~1e-4)."""
    p = PlantParams()
    inputs = _wheel_inputs()
    A6, B6 = speed_commanded(p)
    ref = timing_spectral_radius(inputs, A6, B6, OLD.K(), np.array(OLD.kp), np.array(OLD.ki))
    A, B, Cs, Cp = robust.servo_loop_model(p, robust.ServoCase(speed_filter_s=0.0))
    M, _, _ = robust.lifted_loop(A, B, Cs, Cp, OLD, p)
    assert float(np.max(np.abs(np.linalg.eigvals(M)))) == pytest.approx(ref, abs=1e-9)


def test_the_old_gains_are_found_unstable_where_the_docs_say() -> None:
    """docs/controller.md: the old gains are unstable on the ideal servo and at g = 0.2
    s/rad (with a short speed filter here); stable on the realistic servo. A check that
    called everything stable (or unstable) would pass neither half."""
    p = PlantParams()
    ideal = robust.Case(p, robust.IDEAL_SERVO, 0.0, "ideal")
    stiff = robust.Case(p, robust.ServoCase(duty_gain_s=0.2, speed_filter_s=0.002), 0.005, "")
    real = robust.Case(p, robust.ServoCase(), 0.005, "realistic")
    assert robust.case_figures(OLD, ideal)[0] > 1.0
    assert robust.case_figures(OLD, stiff)[0] > 1.0
    assert robust.case_figures(OLD, real)[0] < 1.0


def test_present_speed_noise_shrinks_with_the_filter() -> None:
    """The quantisation-noise model: zero without a filter, falling as the filter
    lengthens (k / (2 - k) of the differenced angle's variance)."""
    sds = [robust.speed_noise_sd(t) for t in (0.0, 0.002, 0.01, 0.05)]
    assert sds[0] == 0.0
    assert sds[1] > sds[2] > sds[3] > 0.0


def test_the_differenced_speed_is_the_two_position_reads_over_the_period() -> None:
    """motor.speed_from_servo = false: the law's phi-dot is (phi read - phi read a period
    before) / dt (controller.c's k_diff_w of enc_delta), not Present Speed. Two lifted
    states with the same last read and older reads apart by a must command c apart by
    exactly k_dphi a / dt (the PI sees only the last read); Present Speed's state must
    command -k_dphi x its value. A model that kept reading the speed word gives 0 for the
    first, one that dropped the older read or swapped the signs gives 0 or -k a / dt.
    Tolerance: round-off on commands of ~1e2 rad/s."""
    p = PlantParams()
    A, B, Cs, Cp = robust.servo_loop_model(p, robust.ServoCase())
    n = A.shape[0]
    npos, nsp = n + 6, n + 8
    k = np.array([OLD.k_x[2], OLD.k_y[2]])
    _, _, U = robust.lifted_loop(A, B, Cs, Cp, OLD, p, speed_from_servo=True)
    z = np.zeros(n + 10)
    z[nsp : nsp + 2] = (99.0, -99.0)
    assert U @ z == pytest.approx(-k * z[nsp : nsp + 2], rel=1e-12, abs=1e-9)
    _, _, U = robust.lifted_loop(A, B, Cs, Cp, OLD, p, speed_from_servo=False)
    a = np.array([0.01, -0.02])
    moved, still = np.zeros(n + 10), np.zeros(n + 10)
    moved[npos : npos + 2] = still[npos : npos + 2] = still[nsp : nsp + 2] = a
    assert U @ moved - U @ still == pytest.approx(-k * a / robust.DT, rel=1e-9, abs=1e-9)

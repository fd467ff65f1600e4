"""The core's configuration setter (omb_core_configure, host/firmware/core.py configure).

The step runs with the compiled-in configuration as constants while the setter finds the
defaults stored (``cfg_const``), and reads ``cfg`` otherwise (docs/avr.md). So the flag must
be cleared by a change of any element of any field: a field added to omb_config_t but left
out of the setter's comparison would otherwise be ignored by the firmware's step. The two
steps give the same numbers (tests/firmware/test_core_trace.py); here, the setter itself.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis_budget import examples

from omburo.host.firmware import params as prm
from omburo.host.firmware.core import TORQUE_FRAC, Core, configure, from_fix, goal_word_to_units
from omburo.host.firmware.loader import ffi, lib

pytestmark = pytest.mark.ffi


def _elements() -> list[tuple[str, tuple[int, ...]]]:
    """(field, index) of every scalar in omb_config_t, from cffi's view of the struct."""
    out: list[tuple[str, tuple[int, ...]]] = []
    for name, field in ffi.typeof("omb_config_t").fields:
        t = field.type
        if t.kind == "array":
            for i in range(t.length):
                if t.item.kind == "array":
                    out += [(name, (i, j)) for j in range(t.item.length)]
                else:
                    out.append((name, (i,)))
        else:
            out.append((name, ()))
    return out


def _get(cfg: object, name: str, index: tuple[int, ...]) -> int:
    v = getattr(cfg, name)
    for i in index:
        v = v[i]
    return int(v)


def _set(cfg: object, name: str, index: tuple[int, ...], value: int) -> None:
    if not index:
        setattr(cfg, name, value)
        return
    v = getattr(cfg, name)
    for i in index[:-1]:
        v = v[i]
    v[index[-1]] = value


def test_defaults_run_the_constant_step() -> None:
    core = Core()
    assert core.raw.cfg_const == 1
    core.reset()
    core.arm()
    assert core.raw.cfg_const == 1  # restarts keep the configuration and its flag


@pytest.mark.parametrize("name, index", _elements(), ids=lambda v: str(v))
def test_any_changed_element_leaves_the_constant_step(name: str, index: tuple[int, ...]) -> None:
    core = ffi.new("omb_core_t *")
    lib.omb_core_init(core)
    cfg = ffi.new("omb_config_t *", core.cfg)
    old = _get(cfg, name, index)
    _set(cfg, name, index, old - 1 if old > 0 else old + 1)  # in range of every field type
    lib.omb_core_configure(core, cfg)
    assert core.cfg_const == 0
    assert _get(core.cfg, name, index) == _get(cfg, name, index)
    _set(cfg, name, index, old)
    lib.omb_core_configure(core, cfg)  # the defaults again: the constant step again
    assert core.cfg_const == 1


def test_configure_keeps_the_state_and_the_other_fields() -> None:
    core = Core()
    core.arm()
    core.set_velocity(0.2, 0.0)
    for _ in range(5):
        core.step_raw(100, -50, 0, 0, 2048, 2048, 0, 0)
    before = (list(core.raw.vel_ref), list(core.raw.pos_err), int(core.raw.mode))
    kp = list(core.raw.cfg.pi_kp)
    core.configure(pi_ki=(0, 0))
    assert (list(core.raw.vel_ref), list(core.raw.pos_err), int(core.raw.mode)) == before
    assert list(core.raw.cfg.pi_kp) == kp and list(core.raw.cfg.pi_ki) == [0, 0]


def test_configure_takes_the_applications_core() -> None:
    app = ffi.new("app_t *")
    lib.omb_core_init(ffi.addressof(app.core))
    configure(app.core, pi_kp=(0, 0), pi_ki=(0, 0))  # a struct field, not a pointer
    assert list(app.core.cfg.pi_kp) == [0, 0] and app.core.cfg_const == 0


def test_configure_refuses_unknown_fields_and_wrong_lengths() -> None:
    core = Core()
    with pytest.raises(AttributeError):
        core.configure(pi_kd=(0, 0))
    with pytest.raises(ValueError, match="pi_kp"):
        core.configure(pi_kp=(0, 0, 0))
    with pytest.raises(ValueError, match="gain"):
        core.configure(gain=[[0] * 7, [0] * 8])
    assert core.raw.cfg_const == 1  # nothing was stored


@settings(max_examples=examples(60), deadline=None)
@given(st.lists(st.integers(-32768, 32767), min_size=16, max_size=16))
def test_gains_written_through_configure_are_the_law_s(gains: list[int]) -> None:
    """Random gains through the setter: the step's u is omb_law's for the same inputs."""
    core = Core()
    rows = [gains[:8], gains[8:]]
    core.configure(gain=rows, corr_max=0, fall_limit=32767, speed_from_servo=0)
    core.arm()
    core.step_raw(1000, -700, 300, -200, 0, 0, 0, 0)
    x = ffi.new("int16_t[6]", list(core.raw.x))
    u = ffi.new("int16_t[2]")
    zero = ffi.new("int16_t[2]")
    lib.omb_law(ffi.addressof(core.raw.cfg), x, zero, core.raw.psidot_ref, u)
    assert core.last_output().u == (from_fix(u[0], TORQUE_FRAC), from_fix(u[1], TORQUE_FRAC))


def test_constant_step_only_for_velocities_within_the_defaults_limits() -> None:
    """The constant step assumes |vel_ref|, |vel_cmd| <= the defaults' vel_max (its reference
    arithmetic is bounded by them): a state left beyond them by another configuration keeps
    the run-time step, until a configure after a restart."""
    core = Core()
    vmax = list(core.raw.cfg.vel_max)
    core.configure(vel_max=(32767, 32767))
    core.arm()
    core.set_velocity(4.0, 0.0)  # beyond the defaults' 0.5 m/s
    # twice the periods the ramp takes to the defaults' limit at the mode's acc_step
    for _ in range(2 * vmax[0] // core.raw.cfg.acc_step[0]):
        core.step_raw(0, 0, 0, 0, 0, 0, 0, 0)
    assert core.raw.vel_ref[0] > vmax[0]
    core.configure(vel_max=vmax)
    assert core.raw.cfg_const == 0  # the defaults, but not the constant step's state
    core.arm()  # velocities back to zero
    core.configure(vel_max=vmax)
    assert core.raw.cfg_const == 1


def _as_reference(core: object) -> None:
    """The same configuration through the step that reads everything, with no bound on the
    velocities and every row of the law summed saturated (the form that holds for any
    gains): the reference the other steps must equal."""
    core.cfg_const = core.cfg_gains = core.cfg_bounded = 0
    core.law_form[0] = core.law_form[1] = lib.OMB_LAW_SATURATING


def _step_alike(cores: list[object], seed: int, vel_span: int) -> None:
    """Step both cores over the same 200 random sensor words, a velocity command within
    +-vel_span in a tenth of them: the outputs and the state stay equal, byte for byte."""
    import random

    rng = random.Random(seed)
    out = [ffi.new("omb_output_t *"), ffi.new("omb_output_t *")]
    state = ffi.offsetof("omb_core_t", "cfg_const")  # every field before the flags
    for _ in range(200):
        words = [rng.randint(-3000, 3000) for _ in range(4)] + [rng.randint(0, 4095)
                 for _ in range(2)] + [rng.randint(0, 2047) for _ in range(2)]  # fmt: skip
        v = None
        if rng.random() < 0.1:
            v = (rng.randint(-vel_span, vel_span), rng.randint(-vel_span, vel_span))
        for core, o in zip(cores, out, strict=True):
            if v is not None:
                lib.omb_core_set_velocity(core, *v)
            lib.omb_core_step_raw(core, *words, 3, o)
        assert bytes(ffi.buffer(out[0])) == bytes(ffi.buffer(out[1]))
        assert bytes(ffi.buffer(cores[0]))[:state] == bytes(ffi.buffer(cores[1]))[:state]
        if cores[0].mode != lib.OMB_MODE_RUNNING:
            for core in cores:
                lib.omb_core_arm(core)


def _decoupled(gains: list[int]) -> list[list[int]]:
    """Two rows with only their own axis's columns (row r: r, r + 2, r + 4, r + 6) nonzero."""
    return [[g if (j & 1) == r else 0 for j, g in enumerate(gains[8 * r : 8 * r + 8])]
            for r in range(2)]  # fmt: skip


@settings(max_examples=examples(40), deadline=None)
@given(
    st.lists(st.integers(-8191, 8191), min_size=16, max_size=16),
    st.lists(st.integers(-32768, 32767), min_size=8, max_size=8),
    st.integers(0, 2**32 - 1),
)
def test_the_gains_step_computes_what_the_run_time_step_does(
    gains: list[int], pi: list[int], seed: int
) -> None:
    """Decoupled gains summing below 2^16 a row (4 x 8191), the limits the defaults: the
    step that reads only the gains (cfg_gains) gives, step by step over random sensor words
    and velocity commands, the outputs and state of the step that reads everything."""
    cores = []
    for gains_step in (True, False):
        core = ffi.new("omb_core_t *")
        lib.omb_core_init(core)
        cfg = ffi.new("omb_config_t *", core.cfg)
        for r, row in enumerate(_decoupled(gains)):
            for j, g in enumerate(row):
                cfg.gain[r][j] = g
        cfg.pi_kp[0], cfg.pi_kp[1], cfg.pi_ki[0], cfg.pi_ki[1] = pi[:4]
        lib.omb_core_configure(core, cfg)
        assert (core.cfg_const, core.cfg_gains) == (0, 1)
        if not gains_step:
            _as_reference(core)
        lib.omb_core_arm(core)
        cores.append(core)
    _step_alike(cores, seed, 3000)


def _param_config(words: list[int]) -> object:
    """The defaults with parameter i set to words[i] through the board's own setter
    (firmware/app/params.c, app_param_write: the ranges the board accepts)."""
    cfg = ffi.new("omb_config_t *")
    lib.omb_config_default(cfg)
    for i, w in enumerate(words):
        assert lib.app_param_write(cfg, i, w, 0) == lib.APP_PARAM_OK, (prm.PARAMS[i].name, w)
    return cfg


def _param_word(p: prm.ParamDef) -> st.SearchStrategy[int]:
    """A word the board accepts for p: its default, an end of its range, or any in it."""
    word = st.one_of(st.sampled_from([p.default, p.min, p.max]), st.integers(p.min, p.max))
    return word.filter(lambda w: w != 0) if p.flags & lib.APP_PARAM_NONZERO else word


PARAM_WORDS = st.tuples(*(_param_word(p) for p in prm.PARAMS)).map(list)


@settings(max_examples=examples(60), deadline=None)
@given(PARAM_WORDS, st.integers(-32768, 32767), st.integers(-32768, 32767))
def test_every_configuration_the_parameters_can_set_keeps_a_bounded_step(
    words: list[int], vx: int, vy: int
) -> None:
    """Whatever the parameters are set to (each within the range the board accepts), and
    whatever was commanded before, the core runs one of the steps whose cycles
    tests/bench/bench_avr_step.py measures for parameters (constant, gains or bounded),
    never the step with unbounded velocities, which no parameter can reach."""
    core = ffi.new("omb_core_t *")
    lib.omb_core_init(core)
    lib.omb_core_arm(core)
    lib.omb_core_set_velocity(core, vx, vy)
    out = ffi.new("omb_output_t *")
    for _ in range(3):
        lib.omb_core_step_raw(core, 0, 0, 0, 0, 2048, 2048, 0, 0, 3, out)
    lib.omb_core_configure(core, _param_config(words))
    assert core.cfg_const + core.cfg_gains + core.cfg_bounded == 1


@settings(max_examples=examples(40), deadline=None)
@given(PARAM_WORDS, st.integers(0, 2**32 - 1))
def test_the_bounded_step_computes_what_the_run_time_step_does(words: list[int], seed: int) -> None:
    """Any configuration the parameters can set, through the step the core picks for it
    (constant, gains or bounded: omb_core_configure's derived forms and bounds) and through
    the step that reads everything with no bound and sums every row saturated: the same
    outputs and state, step by step over random sensor words and velocity commands. (The
    other derived fields, torque_lim and pi_ilim, are the reference's too: the recorded
    trace digests of tests/firmware/test_core_trace.py check those.)"""
    cores = []
    for picked in (True, False):
        core = ffi.new("omb_core_t *")
        lib.omb_core_init(core)
        lib.omb_core_configure(core, _param_config(words))
        if not picked:
            _as_reference(core)
        lib.omb_core_arm(core)
        cores.append(core)
    _step_alike(cores, seed, 32767)


def test_lowering_the_velocity_limit_clamps_a_command_above_it() -> None:
    """VEL_MAX lowered while a faster command stands: the command is clamped to the new
    limit at once (as omb_core_set_velocity would), and the trapezoid brings the reference
    down to it at acc_step a period; a command within the new limit is kept."""
    core = Core()
    core.arm()
    core.set_velocity(0.4, -0.1)  # within the defaults (0.5 m/s, 0.15 m/s)
    for _ in range(300):
        core.step_raw(0, 0, 0, 0, 2048, 2048, 0, 0)
    fast = list(core.raw.vel_ref)
    assert fast == list(core.raw.vel_cmd) and fast[0] > 819
    acc = int(core.raw.cfg.acc_step[0])
    core.configure(vel_max=(819, int(core.raw.cfg.vel_max[1])))  # 0.2 m/s in Q3.12
    assert list(core.raw.vel_cmd) == [819, fast[1]]
    core.step_raw(0, 0, 0, 0, 2048, 2048, 0, 0)
    assert core.raw.vel_ref[0] == fast[0] - acc  # ramping down, not jumping
    for _ in range(300):
        core.step_raw(0, 0, 0, 0, 2048, 2048, 0, 0)
    assert list(core.raw.vel_ref) == [819, fast[1]]


@pytest.mark.parametrize("limit", [0, 1, 317, 1000, 1023])
def test_the_torque_limit_clamps_exactly_the_goals_beyond_it(limit: int) -> None:
    """Motor 1's torque is u1 = theta1 exactly with a unit gain on theta1 alone (the PI off),
    so a sweep of theta1 sweeps the torque the goal is formed from. The step takes a torque
    beyond the bounds omb_core_configure derives from the limit (tau_above, tau_below in
    controller.c) as the limit itself without the product: its goal units must be those of
    the full limit clamped to +-limit, torque by torque. (A bound one too wide gives limit +
    1 there: planted, it fails; one too narrow gives the same goals, a torque LSB moving the
    goal by less than one unit.)"""
    zeros = (0,) * 8
    units = {}
    for lim in (1023, limit):
        core = Core()
        core.configure(gain=((2048, *zeros[1:]), zeros), pi_kp=(0, 0), pi_ki=(0, 0),
                       fall_limit=32767, torque_limit=lim)  # fmt: skip
        core.arm()
        dirn = int(core.raw.cfg.motor_dir[0])
        got = []
        for theta in range(-8000, 8001):
            core.step_raw(theta, 0, 0, 0, 2048, 2048, 0, 0)
            got.append(dirn * goal_word_to_units(core.last_output().goal_torque[0]))
        assert core.raw.mode == lib.OMB_MODE_RUNNING
        units[lim] = got
    full = units[1023]
    assert max(full) == 1023 and min(full) == -1023  # the sweep reaches the full limit
    assert units[limit] == [max(-limit, min(limit, u)) for u in full]

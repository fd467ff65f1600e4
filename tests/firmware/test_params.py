"""Parameters on the board (firmware/app/params.h, docs/parameters.md), on the host build:
the table, the PARAM_* commands and replies, the EEPROM block."""

from __future__ import annotations

import binascii
import hashlib
import re
from pathlib import Path

import pytest
from test_app_rig import PERIOD_US, Rig

from omburo.host.design.inputs import load_inputs
from omburo.host.firmware import params as prm
from omburo.host.firmware.app import PORT_TELEMETRY
from omburo.host.firmware.facts import ACTUATION_MODE
from omburo.host.firmware.loader import ffi, lib
from omburo.host.firmware.telemetry import disarm_command

pytestmark = pytest.mark.ffi
ROOT = Path(__file__).resolve().parents[2]

FLAG_DEFAULTS = int(lib.APP_FLAG_PARAM_DEFAULTS)
K1_TH1 = prm.by_name("K1_TH1")  # safe while armed
FALL = prm.by_name("FALL_LIMIT")  # not safe while armed
CORR = prm.by_name("CORR_MAX")

# The table's order, names and types as of APP_PARAM_VERSION: a block saved by a build
# whose table differs must read as "old", so a change of the table has to change the
# version. This fingerprint fails when the table changes and the version did not.
FINGERPRINTS = {1: "c5e9"}


def fingerprint() -> str:
    text = ";".join(f"{p.name}:{p.type}:{p.offset}" for p in prm.PARAMS)
    return hashlib.sha256(text.encode()).hexdigest()[:4]


def ask(rig: Rig, frame: bytes, cmd: int, periods: int = 2) -> prm.Reply:
    """Send frame on the telemetry port, run `periods` control periods, the one reply."""
    start = len(rig.telemetry_bytes)
    rig.fw.push(PORT_TELEMETRY, frame)
    rig.run_us(periods * PERIOD_US)
    got = [r for r in prm.ReplyStream().feed(bytes(rig.telemetry_bytes[start:])) if r.cmd == cmd]
    assert len(got) == 1, got
    return got[0]


def disarmed_rig(eeprom: bytes | None = None) -> Rig:
    rig = Rig(eeprom=eeprom)
    rig.boot()
    rig.fw.push(PORT_TELEMETRY, disarm_command())
    rig.run_us(2 * PERIOD_US)
    assert rig.fw.state == "fault"
    return rig


def block(values: list[int], version: int = prm.VERSION, crc_fix: int = 0) -> bytes:
    """An EEPROM block as params.h describes it, built here from the description."""
    body = b"OP" + bytes((version, len(values)))
    body += b"".join(v.to_bytes(2, "little", signed=True) for v in values)
    crc = binascii.crc_hqx(body, 0xFFFF) ^ crc_fix
    return body + crc.to_bytes(2, "little")


def test_the_table_describes_the_core_configuration() -> None:
    assert len(prm.PARAMS) == prm.BLOCK_BYTES // 2 - 3
    assert len({p.name for p in prm.PARAMS}) == len(prm.PARAMS)
    cfg = ffi.new("omb_config_t *")
    lib.omb_config_default(cfg)
    for p in prm.PARAMS:
        assert p.min <= p.default <= p.max, p
        assert int(lib.app_param_read(cfg, p.index)) == p.default
    # the defaults are the generated header's (one definition, read both ways)
    header = (ROOT / "firmware/core/gains_generated.h").read_text()
    assert prm.params_from_header(header) == {p.name: p.default for p in prm.PARAMS}
    assert fingerprint() == FINGERPRINTS[prm.VERSION], "table changed: bump APP_PARAM_VERSION"


def test_crc_is_ccitt_false() -> None:
    # CRC-16/CCITT-FALSE's check value: "123456789" -> 0x29B1 (the catalogue's)
    crc = 0xFFFF
    for b in b"123456789":
        crc = int(lib.app_param_crc(crc, b))
    assert crc == 0x29B1 == binascii.crc_hqx(b"123456789", 0xFFFF)


def test_list_get_set_save_reset_round_trip() -> None:
    rig = disarmed_rig()
    r = ask(rig, prm.count_command(), prm.CMD_PARAM_COUNT)
    assert (r.ok, r.data[0], prm.LOAD_NAMES[r.data[1]]) == (True, len(prm.PARAMS), "blank")
    for p in prm.PARAMS:
        v = prm.decode_value(ask(rig, prm.get_command(p.index), prm.CMD_PARAM_GET, periods=1))
        assert (v.name, v.value, v.default, v.min, v.max) == (p.name, p.default, p.default,
                                                              p.min, p.max)  # fmt: skip
    r = ask(rig, prm.set_command(FALL.index, 3000), prm.CMD_PARAM_SET)
    assert r.ok and prm.decode_value(r).value == 3000 == rig.fw.app.core.cfg.fall_limit
    assert rig.fw.eeprom_writes() == 0  # a set is not saved
    r = ask(rig, prm.save_command(), prm.CMD_PARAM_SAVE)
    values = [p.default for p in prm.PARAMS]
    values[FALL.index] = 3000
    assert rig.fw.eeprom()[: prm.BLOCK_BYTES] == block(values)
    # every byte of the erased EEPROM that is not already 0xFF was programmed, once
    assert r.ok and r.data[0] == sum(b != 0xFF for b in block(values)) == rig.fw.eeprom_writes()
    # a second save of the same values programs nothing (only changed bytes are written)
    assert ask(rig, prm.save_command(), prm.CMD_PARAM_SAVE).data[0] == 0
    r = ask(rig, prm.reset_command(), prm.CMD_PARAM_RESET)
    assert r.ok and rig.fw.app.core.cfg.fall_limit == FALL.default
    assert rig.fw.eeprom()[: prm.BLOCK_BYTES] == block(values)  # reset does not save
    # a restart boots on the saved block
    again = Rig(eeprom=rig.fw.eeprom())
    again.boot()
    assert again.fw.app.core.cfg.fall_limit == 3000
    assert prm.LOAD_NAMES[ask(again, prm.count_command(), prm.CMD_PARAM_COUNT).data[1]] == "loaded"


def test_out_of_range_and_unknown_are_refused_with_the_reason() -> None:
    rig = disarmed_rig()
    for p, value in ((CORR, CORR.max + 1), (CORR, -1), (prm.by_name("MOTOR_DIR1"), 0)):
        r = ask(rig, prm.set_command(p.index, value), prm.CMD_PARAM_SET)
        assert prm.RESULT_NAMES[r.result] == "range"
        assert prm.decode_value(r).value == p.default  # unchanged, and said so
    assert rig.fw.app.core.cfg.corr_max == CORR.default
    r = ask(rig, prm.set_command(len(prm.PARAMS), 0), prm.CMD_PARAM_SET)
    assert prm.RESULT_NAMES[r.result] == "index"
    r = ask(rig, prm.set_command(CORR.index, CORR.max), prm.CMD_PARAM_SET)  # the bound itself: in
    assert r.ok


def test_coupled_gains_are_refused_by_the_board() -> None:
    """Every off-block gain (row 1 on the axis-2 columns, row 2 on the axis-1 columns) is
    refused with the range reason, whatever its sign, and the core keeps the zero; an own
    column's gain is taken (docs/parameters.md: the plant decouples, and the decoupled step
    is the one within the cycle budget). Planted bug: GAIN_LIM giving GAIN_MAX to every
    column lets K1_TH2 = 1 through and fails the first assert."""
    rig = disarmed_rig()
    off = [p for p in prm.PARAMS if p.index < 16 and (p.index % 8) % 2 != p.index // 8]
    assert [p.name for p in off] == ["K1_TH2", "K1_DTH2", "K1_DPHI2", "H1_PSI2",
                                     "K2_TH1", "K2_DTH1", "K2_DPHI1", "H2_PSI1"]  # fmt: skip
    for p in off:
        for value in (1, -1, 32767):
            r = ask(rig, prm.set_command(p.index, value), prm.CMD_PARAM_SET)
            assert prm.RESULT_NAMES[r.result] == "range", (p.name, value)
    assert all(rig.fw.app.core.cfg.gain[0][j] == 0 for j in (1, 3, 5, 7))
    assert all(rig.fw.app.core.cfg.gain[1][j] == 0 for j in (0, 2, 4, 6))
    r = ask(rig, prm.set_command(K1_TH1.index, 32767), prm.CMD_PARAM_SET)
    assert r.ok


def test_the_design_writes_no_set_the_board_refuses(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A design whose set holds a value the board refuses (here an off-block gain planted
    into the header's parameters) writes no parameter file, exits 1 and names it; the
    design as it is passes that check (test above: design --params exits 0)."""
    from omburo.host.cli import main

    real = prm.params_from_header

    def coupled(text: str) -> dict[str, int]:
        return {**real(text), "K2_TH1": 7}

    monkeypatch.setattr(prm, "params_from_header", coupled)
    out = tmp_path / "design.param"
    assert main(["design", "--params", str(out)]) == 1
    assert not out.exists()
    assert "K2_TH1 7: outside its range [0, 0]" in capsys.readouterr().err
    assert prm.out_of_range(real((ROOT / "firmware/core/gains_generated.h").read_text())) == []


def test_while_armed_only_safe_parameters_change() -> None:
    rig = Rig()
    rig.boot()
    r = ask(rig, prm.set_command(FALL.index, 3000), prm.CMD_PARAM_SET)
    assert prm.RESULT_NAMES[r.result] == "armed" and rig.fw.app.core.cfg.fall_limit == FALL.default
    for cmd in (prm.CMD_PARAM_SAVE, prm.CMD_PARAM_RESET):
        frame = prm.save_command() if cmd == prm.CMD_PARAM_SAVE else prm.reset_command()
        assert prm.RESULT_NAMES[ask(rig, frame, cmd).result] == "armed"
    r = ask(rig, prm.set_command(K1_TH1.index, K1_TH1.default - 100), prm.CMD_PARAM_SET)
    assert r.ok and rig.fw.app.core.cfg.gain[0][0] == K1_TH1.default - 100
    assert rig.fw.state == "run"
    assert rig.fw.eeprom_writes() == 0


def test_a_set_takes_effect_at_the_next_control_period() -> None:
    rig = Rig()
    rig.boot()
    steps = len([f for f in rig.frames if f.is_step])
    rig.run_until(lambda: len([f for f in rig.frames if f.is_step]) > steps)  # just stepped
    start = len(rig.telemetry_bytes)
    rig.fw.push(PORT_TELEMETRY, prm.set_command(K1_TH1.index, 1234))
    rig.exchange()  # the command is read; no step has run since
    assert rig.fw.app.core.cfg.gain[0][0] == K1_TH1.default  # not yet: waits for the period
    assert rig.fw.app.param_due == K1_TH1.index + 1
    assert not prm.ReplyStream().feed(bytes(rig.telemetry_bytes[start:]))
    n = len(rig.frames)
    rig.run_until(lambda: any(f.is_step for f in rig.frames[n:]))
    # the step that followed ran with it, and its reply came just before that step's frame
    assert rig.fw.app.core.cfg.gain[0][0] == 1234 and rig.fw.app.param_due == 0
    tail = bytes(rig.telemetry_bytes[start:])
    (reply,) = prm.ReplyStream().feed(tail)
    assert reply.ok and prm.decode_value(reply).value == 1234
    assert tail.index(prm.REPLY_SYNC) < tail.index(bytes((0xA5, 0x5A)))
    # a second set before that period is answered busy at once (the client sends it again)
    start = len(rig.telemetry_bytes)
    rig.fw.push(PORT_TELEMETRY, prm.set_command(K1_TH1.index, 1) + prm.set_command(CORR.index, 1))
    rig.exchange()
    got = prm.ReplyStream().feed(bytes(rig.telemetry_bytes[start:]))
    assert [(prm.RESULT_NAMES[r.result], r.data[0]) for r in got] == [("busy", CORR.index)]


@pytest.mark.parametrize(
    ("why", "image"),
    [
        ("bad_crc", block([p.default + (p.index == 20) for p in prm.PARAMS], crc_fix=1)),
        ("bad_crc", b"XP" + block([p.default for p in prm.PARAMS])[2:]),
        ("old", block([p.default for p in prm.PARAMS], version=prm.VERSION + 1)),
        ("bad_value", block([p.default if p is not CORR else CORR.max + 1 for p in prm.PARAMS])),
    ],
)
def test_a_bad_block_boots_on_the_defaults_and_says_so(why: str, image: bytes) -> None:
    rig = Rig(eeprom=image)
    rig.boot()
    assert rig.fw.app.core.cfg.corr_max == CORR.default
    assert prm.LOAD_NAMES[ask(rig, prm.count_command(), prm.CMD_PARAM_COUNT).data[1]] == why
    assert rig.frames and all(f.flags & FLAG_DEFAULTS for f in rig.frames)
    assert rig.fw.eeprom_writes() == 0


def test_a_good_block_and_a_blank_eeprom_raise_no_flag() -> None:
    values = [p.default for p in prm.PARAMS]
    values[CORR.index] = 2000
    for image, corr in ((block(values), 2000), (None, CORR.default)):
        rig = Rig(eeprom=image)
        rig.boot()
        rig.run_us(3 * PERIOD_US)
        assert rig.fw.app.core.cfg.corr_max == corr
        assert not any(f.flags & FLAG_DEFAULTS for f in rig.frames)


def test_param_files_and_words() -> None:
    assert CORR.word("0.25") == round(0.25 * 2**13) and CORR.word("100") == 100
    with pytest.raises(ValueError, match="not a number"):
        CORR.word("x")


def test_the_design_writes_the_parameter_set_that_load_sets(tmp_path: Path) -> None:
    """``omburo design --params FILE``: the design's words as parameters, the file that
    ``omburo param load`` reads; a gains.toml changed in one weight moves the gains."""
    from omburo.host.cli import main

    out = tmp_path / "design.param"
    assert main(["design", "--params", str(out)]) == 0
    assert prm.read_param_file(out) == {p.name: p.default for p in prm.PARAMS}
    toml = (ROOT / "host/gains.toml").read_text()
    changed = tmp_path / "gains.toml"
    # the LQR's first state weight halved and the wheel law's first gain made 0.9 of itself
    # (whatever their values): the first moves the torque mode's gains, the second the wheel
    # mode's (half of it the design refuses)
    halved = toml
    for key, by in (("q", 0.5), ("k_x", 0.9)):
        halved = re.sub(rf"^{key} = \[([0-9.eE+-]+)",
                        lambda m, k=key, f=by: f"{k} = [{float(m[1]) * f:.6g}", halved,
                        count=1, flags=re.M)  # fmt: skip
    changed.write_text(halved)
    assert changed.read_text() != toml, "the test's edit of gains.toml no longer applies"
    assert main(["design", "--config", str(changed), "--params", str(out)]) == 0
    values = prm.read_param_file(out)
    assert values["K1_TH1"] != K1_TH1.default and values["TORQUE_LIMIT"] == 1023
    for k, v in values.items():
        p = prm.by_name(k)
        assert p.min <= v <= p.max


def test_a_bad_param_file_line_is_named(tmp_path: Path) -> None:
    f = tmp_path / "x.param"
    f.write_text("# ok\nK1_TH1 100\nNOPE 3\n")
    with pytest.raises(ValueError, match=r"x.param:3: no parameter 'NOPE'"):
        prm.read_param_file(f)


# the build's OMB_GAIN_FRAC: format.gain_frac, or wheel.gain_frac in wheel mode
GAIN_FRAC = load_inputs(mode=ACTUATION_MODE).gain_frac


def test_docs_table_names_every_parameter_with_its_range() -> None:
    """docs/parameters.md's table: each name (or a NAME1 .. NAME2 span of the table's
    order) with the table's type, frac and range."""
    rows = re.findall(r"^\| (`[^|]+) \| (\w+) \| (\d+|G) \| (-?\d+) \| (-?\d+) \|",
                      (ROOT / "docs/parameters.md").read_text(), re.M)  # fmt: skip
    names = [p.name for p in prm.PARAMS]
    seen = set()
    for cell, typ, frac, lo, hi in rows:
        listed = re.findall(r"`(\w+)`", cell)
        if ".." in cell:
            a, b = names.index(listed[0]), names.index(listed[1])
            listed = names[a : b + 1]
        for name in listed:
            p = prm.by_name(name)
            # G: the gains' OMB_GAIN_FRAC, which the actuation mode's design chooses
            want = GAIN_FRAC if frac == "G" else int(frac)
            assert (p.type, p.frac, p.min, p.max) == (typ, want, int(lo), int(hi)), name
            seen.add(name)
    assert seen == set(names)

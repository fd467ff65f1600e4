"""Commands to the board on the telemetry port (firmware/protocol/command.h)."""

from __future__ import annotations

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from test_app_rig import PERIOD_US, Rig

from omburo.host.firmware.app import PORT_TELEMETRY
from omburo.host.firmware.loader import ffi, lib
from omburo.host.firmware.telemetry import (
    CMD_SET_VELOCITY,
    disarm_command,
    encode_command,
    velocity_command,
)

pytestmark = pytest.mark.ffi


def gap_us() -> int:
    """The build's APP_CMD_GAP_US (firmware/options.h), read from the C."""
    c = ffi.new("app_config_t *")
    lib.app_config_get(c)
    return int(c.cmd_gap_us)


def feed(p, data: bytes, t_us: int = 0) -> list[tuple[int, bytes]]:
    """Every byte of data at t_us, and the commands it completed (feed, then poll)."""
    out = ffi.new("app_cmd_t *")
    got = []
    for b in data:
        ok = lib.app_cmd_feed(p, b, t_us, out)
        while ok:
            got.append((out.cmd, bytes(out.args)[: out.n_args]))
            ok = lib.app_cmd_poll(p, t_us, out)
    return got


def poll(p, t_us: int) -> list[tuple[int, bytes]]:
    out = ffi.new("app_cmd_t *")
    got = []
    while lib.app_cmd_poll(p, t_us, out):
        got.append((out.cmd, bytes(out.args)[: out.n_args]))
    return got


def new_parser(gap: int | None = None):
    p = ffi.new("app_cmd_parser_t *")
    lib.app_cmd_init(p, gap_us() if gap is None else gap)
    return p


def parse(data: bytes) -> tuple[list[tuple[int, bytes]], int]:
    p = new_parser()
    return feed(p, data), p.n_bad


@given(st.integers(-32768, 32767), st.integers(-32768, 32767))
def test_velocity_command_round_trip(vx: int, vy: int) -> None:
    frame = velocity_command(vx / 4096, vy / 4096)
    got, bad = parse(frame)
    assert bad == 0 and len(got) == 1
    c = ffi.new("app_cmd_t *", {"cmd": got[0][0], "n_args": 4, "args": list(got[0][1])})
    assert (lib.app_cmd_i16(c, 0), lib.app_cmd_i16(c, 2)) == (vx, vy)


@given(st.binary(max_size=200), st.binary(max_size=40))
def test_garbage_around_a_command_does_not_hide_it(before: bytes, after: bytes) -> None:
    """Any prefix that does not itself end inside a frame header leaves the command intact."""
    frame = velocity_command(0.1, -0.05)
    got, _ = parse(before + b"\x00" * 12 + frame + after)
    assert (CMD_SET_VELOCITY, frame[4:8]) in got


def test_bad_frames_are_counted_and_dropped() -> None:
    good = velocity_command(0.2, 0.0)
    corrupt = bytearray(good)
    corrupt[5] ^= 0x01
    wrong_len = encode_command(CMD_SET_VELOCITY, b"\x00\x00")  # 2 argument bytes, needs 4
    unknown = encode_command(0x7E, b"")
    got, bad = parse(bytes(corrupt) + wrong_len + unknown + good)
    assert got == [(CMD_SET_VELOCITY, good[4:8])]
    assert bad == 3


def test_the_app_takes_the_velocity_and_a_disarm() -> None:
    rig = Rig()
    rig.boot()
    rig.fw.push(PORT_TELEMETRY, velocity_command(0.25, -0.1))
    rig.run_us(PERIOD_US)
    core = rig.fw.app.core
    assert (core.vel_cmd[0], core.vel_cmd[1]) == (round(0.25 * 4096), round(-0.1 * 4096))
    rig.fw.push(PORT_TELEMETRY, disarm_command())
    rig.run_us(3 * PERIOD_US)
    assert rig.fw.state == "fault"
    assert rig.fw.fault[0] == "command"
    assert all(s.regs[24] == 0 for s in rig.bus.servos.values())  # torque enable (24) off


def test_documented_example_frame() -> None:
    # docs/telemetry.md: SET_VELOCITY 0.1 m/s, 0 m/s
    assert velocity_command(0.1, 0.0) == bytes.fromhex("A55B05019A010000A133")


# --- resynchronisation and the gap (issue 18: a DISARM after a partial frame was lost)

DISARM = disarm_command()
GOOD = [DISARM, velocity_command(0.1, -0.2), velocity_command(-1.5, 0.0)]


def truncations() -> st.SearchStrategy[bytes]:
    """Frames cut before their last byte: never complete, but each a valid start."""
    frames = st.sampled_from(GOOD) | st.builds(
        encode_command, st.integers(0, 255), st.binary(max_size=8)
    )
    return frames.flatmap(lambda f: st.integers(1, len(f) - 1).map(lambda k: f[:k]))


def garbage() -> st.SearchStrategy[bytes]:
    """Noise, sync bytes and truncated frames in any order (no complete good frame: each
    truncation ends a byte or more before its checksum does)."""
    piece = (
        st.binary(max_size=12)
        | st.sampled_from([b"\xa5", b"\xa5\x5b", b"\xa5\x5b\x01", b"\xa5\x5b\x09", b"\x5b"])
        | truncations()
    )
    return st.lists(piece, max_size=6).map(b"".join)


def complete_frames(data: bytes) -> list[tuple[int, bytes]]:
    """Good frames anywhere in data (a frame by chance inside the garbage), by brute force
    from the frame's definition (telemetry.encode_command), not the C's logic."""
    found = []
    for i in range(len(data) - 5):
        if data[i : i + 2] != b"\xa5\x5b" or not 1 <= data[i + 2] <= 9:
            continue
        n = data[i + 2] - 1
        cmd, args = data[i + 3], data[i + 4 : i + 4 + n]
        if {CMD_SET_VELOCITY: 4, 0x02: 0}.get(cmd) == n and len(args) == n:
            if data[i : i + 6 + n] == encode_command(cmd, args):
                found.append((cmd, args))
    return found


@given(garbage(), st.sampled_from(GOOD))
def test_any_garbage_then_a_command_yields_exactly_that_command(junk: bytes, frame: bytes) -> None:
    """The garbage arrives, then (later or at once) the good frame, then the line goes
    quiet: the command comes out exactly once, and nothing else does. A partial frame in
    the garbage that swallowed the command's first bytes is dropped by the resync (a bad
    candidate loses only its first byte) or, when it is still waiting for bytes that never
    come (LEN 9 announces more bytes than the command has), by the gap."""
    want = [(frame[3], frame[4:-2])]
    assume(complete_frames(junk + frame) == want)  # no good frame of the garbage's own
    gap = gap_us()
    p = new_parser()
    got = feed(p, junk, 1000) + feed(p, frame, 1000)
    got += poll(p, 1000 + gap + 1)  # the line went quiet
    assert got == want
    assert lib.app_cmd_pending(p) == 0


def disarms_in(data: bytes) -> int:
    """Occurrences of the DISARM frame's six bytes in data (they cannot overlap: its only
    A5 is its first byte)."""
    return sum(data[i : i + len(DISARM)] == DISARM for i in range(len(data)))


@given(garbage(), st.sampled_from(GOOD), st.integers(0, 3))
def test_the_command_comes_at_once_when_more_bytes_follow(
    junk: bytes, frame: bytes, repeats: int
) -> None:
    """Without any gap, every copy of a repeated command comes out, the first one included:
    a bad candidate is decided within the 14 bytes of the longest frame and loses only its
    first byte. Every DISARM in the stream comes out, whatever the garbage (issue 27: this
    test once assumed away a garbage whose SET_VELOCITY head took a DISARM's bytes, exactly
    the case that lost it); the exact list is checked where the garbage holds no good frame
    of its own and none takes the commands' bytes."""
    stream = junk + frame * (2 + repeats)
    want = [(frame[3], frame[4:-2])] * (2 + repeats)
    p = new_parser()
    got = feed(p, stream, 0)
    assert sum(c == 0x02 for c, _ in got) == disarms_in(stream)
    if complete_frames(stream) == want:
        assert got == want
    assert lib.app_cmd_pending(p) == 0


def hides_a_disarm(head: bytes) -> bool:
    """The head and a DISARM's first bytes make one good SET_VELOCITY (issue 27)."""
    frame = (head + DISARM)[:10]
    return len(head) < 10 and frame == encode_command(CMD_SET_VELOCITY, frame[4:8])


def hiding_heads() -> list[bytes]:
    """SET_VELOCITY heads of 5 to 9 bytes that hide a DISARM, by brute force over the
    head's last two free bytes (the last one, for 5 bytes) with the free bytes before them
    zero or 0x11: the checksum's two bytes are two equations, so about one head in 65,536 of
    each length does it (issue 27 met 5 in 327,680 random ones)."""
    found = []
    for k in range(5, 10):
        free = k - 4
        for fill in (0x00, 0x11):
            lead = bytes([0xA5, 0x5B, 0x05, CMD_SET_VELOCITY]) + bytes([fill] * max(free - 2, 0))
            for v in range(256 ** min(free, 2)):
                head = lead + v.to_bytes(min(free, 2), "big")
                if hides_a_disarm(head):
                    found.append(head)
    return found


HIDING = hiding_heads()


def every_head() -> list[bytes]:
    """Every head (every strict prefix) of every frame type: SET_VELOCITY (those of GOOD
    and those of HIDING), DISARM, and frames of every LEN 1..9 with an unknown command and
    with each known one."""
    frames = list(GOOD) + [h + DISARM[: 10 - len(h)] for h in HIDING]
    for n in range(9):
        for cmd in (0x7E, CMD_SET_VELOCITY, 0x02):
            frames.append(encode_command(cmd, bytes(range(0x30, 0x30 + n))))
    return sorted({f[:k] for f in frames for k in range(1, len(f))})


HEADS = every_head()


def test_heads_that_hide_a_disarm_are_among_them() -> None:
    """The head of issue 27 (A5 5B 05 01 A4 57) and others of every length from 6 to 9
    bytes (so the test below meets the case it guards against)."""
    assert bytes.fromhex("a55b0501a457") in HIDING
    assert {len(h) for h in HIDING} >= {6, 7, 8, 9}
    assert set(HIDING) <= set(HEADS)


@pytest.mark.parametrize("gap", [False, True], ids=["no gap", "gap"])
def test_a_disarm_after_every_head_of_every_frame_is_never_lost(gap: bool) -> None:
    """Each head, then a DISARM (at once, or after a quiet line): the DISARM comes out at
    its last byte, once; before the fix five heads made it a SET_VELOCITY's arguments."""
    g = gap_us()
    for head in HEADS:
        p = new_parser()
        got = feed(p, head, 0)
        got += feed(p, DISARM, g + 1 if gap else 0)
        assert [c for c, _ in got].count(0x02) == 1 + disarms_in(head), head.hex()
        assert got[-1] == (0x02, b""), head.hex()


@pytest.mark.parametrize("head", ["a55b0501a457", "a55b0501a4"], ids=["issue27", "shorter"])
def test_the_app_disarms_after_the_head_of_issue_27(head: str) -> None:
    """Through the application: the head of a SET_VELOCITY and a DISARM in one burst; the
    app goes to FAULT (command) and the torque goes off (before the fix: armed, a new
    velocity set)."""
    rig = Rig()
    rig.boot()
    rig.fw.push(PORT_TELEMETRY, bytes.fromhex(head) + disarm_command())
    rig.run_us(2 * PERIOD_US)
    assert rig.fw.state == "fault" and rig.fw.fault[0] == "command"
    assert all(s.regs[24] == 0 for s in rig.bus.servos.values())


PARTIALS = [b"\xa5\x5b", b"\xa5\x5b\x01", b"\xa5\x5b\x09"] + [
    velocity_command(0.3, -0.3)[:k] for k in range(1, 10)
]


@pytest.mark.parametrize("prefix", PARTIALS, ids=lambda b: b.hex())
def test_a_disarm_after_a_partial_frame_is_found_at_once(prefix: bytes) -> None:
    """The bug of issue 18: A5 5B, A5 5B 01 or a truncated SET_VELOCITY before a DISARM
    made the old parser eat the DISARM. Now the candidate fails by the DISARM's last byte at
    the latest (a LEN or command that cannot be at once, the checksum of a SET_VELOCITY
    whose 10 bytes end with the DISARM's) and the rescan finds the DISARM, with no gap."""
    p = new_parser()
    assert feed(p, prefix + DISARM, 0) == [(0x02, b"")]
    assert p.n_ok == 1 and lib.app_cmd_pending(p) == 0


def test_a_frame_with_a_gap_inside_is_dropped() -> None:
    """Bytes of one frame more than the gap apart are two pieces of nothing: the frame is
    dropped (counted in n_gap), the next one is taken."""
    gap = gap_us()
    frame = velocity_command(0.5, 0.5)
    p = new_parser()
    assert feed(p, frame[:5], 0) == []
    assert feed(p, frame[5:], gap + 1) == []
    assert p.n_gap == 1 and lib.app_cmd_pending(p) == 0
    assert feed(p, frame, 2 * gap) == [(CMD_SET_VELOCITY, frame[4:8])]
    # within the gap, byte by byte: taken
    p = new_parser()
    got = []
    for k, b in enumerate(frame):
        got += feed(p, bytes([b]), k * gap)
    assert got == [(CMD_SET_VELOCITY, frame[4:8])] and p.n_gap == 0


def test_the_gap_is_measured_across_the_clock_wrap() -> None:
    """hal_micros wraps at 2^32 (71 minutes): the gap is the unsigned difference."""
    frame = DISARM
    p = new_parser()
    assert feed(p, frame[:3], 0xFFFFFF00) == []
    assert feed(p, frame[3:], 0x00000010) == [(0x02, b"")]  # 0x110 us later: no gap


def test_the_gap_is_a_few_byte_times_plus_the_loop() -> None:
    """firmware/options.h: three byte times of 10 bits at the command port's baud plus 4 ms, below
    a control period (8 ms) so a held DISARM still acts within one."""
    c = ffi.new("app_config_t *")
    lib.app_config_get(c)
    assert c.cmd_gap_us == 4000 + 3 * 10 * 1_000_000 // c.telemetry_baud
    assert c.cmd_gap_us < PERIOD_US


@pytest.mark.parametrize("prefix", [b"\xa5\x5b", b"\xa5\x5b\x01", b"\xa5\x5b\x09"])
def test_the_app_disarms_after_a_partial_frame(prefix: bytes) -> None:
    """Through the application: a partial frame, then DISARM; the torque goes off within
    the gap and a period (before the fix the app stayed armed)."""
    rig = Rig()
    rig.boot()
    rig.fw.push(PORT_TELEMETRY, prefix + disarm_command())
    rig.run_us(gap_us() + 2 * PERIOD_US)
    assert rig.fw.state == "fault" and rig.fw.fault[0] == "command"
    assert all(s.regs[24] == 0 for s in rig.bus.servos.values())

"""Lockstep: the device process driven over its control socket, deterministic by seed."""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import termios
import time
import tty

import pytest

from omburo.protocol import dynamixel as dxl
from omburo.protocol import mip
from omburo.sim_hw.devices.engine import Engine, EngineConfig
from omburo.sim_hw.runtime.client import LockstepClient, SimHwProcess
from omburo.sim_hw.runtime.lockstep import MAX_REQUEST_BYTES


def open_raw(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd, termios.TCSANOW)
    return fd


def read_n(fd: int, n: int, timeout: float = 5.0) -> bytes:
    buf = b""
    while len(buf) < n:
        r, _, _ = select.select([fd], [], [], timeout)
        assert r, f"only {len(buf)} of {n} bytes"
        buf += os.read(fd, n - len(buf))
    return buf


def run_script(args: list[str], fork: bool = False) -> tuple[bytes, bytes, list[float]]:
    """A fixed exchange over 0.3 s of simulated time: every byte the host receives."""
    got_dxl, got_imu = bytearray(), bytearray()
    with SimHwProcess(["--lockstep", *args], fork=fork) as p:
        fd_d, fd_i = open_raw(p.info["dynamixel"]), open_raw(p.info["imu"])
        with LockstepClient(p.info["control"]) as client:
            setup = [
                mip.filter_message_format([(0x05, 1), (0x0E, 1)]),
                mip.stream_enable(mip.StreamDevice.FILTER),
                mip.resume(),
            ]
            t = 0.0
            for k in range(300):  # 1 ms steps
                t_next = round((k + 1) * 1e-3, 9)
                req_d = b""
                if k % 8 == 0:  # a 125 Hz loop: read both servos, set a torque
                    req_d = dxl.bulk_read([(1, 36, 8), (2, 36, 8)])
                    req_d += dxl.sync_write(71, 2, {1: bytes([k % 200, 0]), 2: b"\x10\x04"})
                req_i = setup[k] if k < len(setup) else b""
                os.write(fd_d, req_d)
                os.write(fd_i, req_i)
                rep = client.advance(t_next, dxl=[[t, len(req_d)]], imu=len(req_i))
                got_dxl += read_n(fd_d, rep["dxl"])
                got_imu += read_n(fd_i, rep["imu"])
                t = t_next
            state = rep["state"]["state"]
            client.request(op="stop")
        os.close(fd_d)
        os.close(fd_i)
    assert p.proc.returncode == 0
    return bytes(got_dxl), bytes(got_imu), state


@pytest.mark.slow
def test_lockstep_is_deterministic_by_seed() -> None:
    args = ["--seed", "11", "--theta0-deg", "1,0.5"]
    a = run_script(args)
    b = run_script(args)
    assert a == b  # the same bytes, to the last one, and the same plant state
    d_bytes, i_bytes, _ = a
    # the bus answered every bulk read (38 polls x 2 servos x 14 bytes, the last poll's
    # replies may still be on the wire at the end)
    st = dxl.StreamDecoder("status", gap_s=None).feed(d_bytes)
    assert len(st) >= 2 * 37 and all(s.error == 0 for s in st)
    packets = mip.StreamDecoder().feed(i_bytes)
    # 500 Hz of 38-byte filter packets needs 190 kbit/s: at 115200 baud the link carries
    # 115200 / 10 / 38 = 303 packets/s, so ~90 in 0.3 s; the rest are overruns
    n = sum(p.descriptor_set == 0x82 for p in packets)
    assert 80 <= n <= 92
    c = run_script(["--seed", "12", "--theta0-deg", "1,0.5"])
    assert c[1] != i_bytes  # another seed, other noise


def test_a_forked_device_process_is_the_same_program() -> None:
    """SimHwProcess(fork=True) (the lockstep runner's) gives the bytes and state of a new
    interpreter's, shuts down as cleanly (status 0, checked in run_script) and reports
    bad options the same way."""
    args = ["--seed", "4", "--theta0-deg", "0.5,-1", "--dxl-tx-faults", "corrupt=0.01"]
    assert run_script(args, fork=True) == run_script(args)
    with pytest.raises(RuntimeError, match=r"did not start.*ids"):
        SimHwProcess(["--lockstep", "--ids", "1,1"], fork=True)


def test_lockstep_matches_the_in_process_engine() -> None:
    """The pty and socket layer adds nothing: the same stamped input, the same output."""
    req = dxl.read(1, 36, 2) + dxl.ping(2)
    with SimHwProcess(["--lockstep", "--seed", "3"]) as p:
        fd = open_raw(p.info["dynamixel"])
        with LockstepClient(p.info["control"]) as client:
            os.write(fd, req)
            rep = client.advance(0.004, dxl=[[0.001, len(req)]], times=True)
            got = read_n(fd, rep["dxl"])
        os.close(fd)
    e = Engine(EngineConfig(seed=3))
    e.feed_dxl(req, start=0.001)
    e.advance_to(0.004)
    data, times = e.dxl_link.take_output(0.004)
    assert got == data and rep["dxl_times"] == pytest.approx(times, abs=1e-12)


def _stream_filter(fd: int, client: LockstepClient) -> None:
    """Filter packets at 125 Hz (decimation 4 of 500 Hz), as the firmware sets the GX4."""
    cmds = mip.filter_message_format([(0x05, 4), (0x0E, 4)])
    cmds += mip.stream_enable(mip.StreamDevice.FILTER) + mip.resume()
    os.write(fd, cmds)
    rep = client.advance(0.02, imu=[[0.0, len(cmds)]])
    read_n(fd, rep["imu"])


def test_state_at_is_the_advance_it_stands_for() -> None:
    """A client may skip an advance that would bring nothing but the state (the answers'
    "quiet" says when output can come next): the next request's state_at gets there on
    the way, and every byte and number is the same as with the advance made."""
    runs = []
    for merged in (False, True):
        with SimHwProcess(["--lockstep", "--seed", "2", "--theta0-deg", "1,0"]) as p:
            fd_d, fd_i = open_raw(p.info["dynamixel"]), open_raw(p.info["imu"])
            with LockstepClient(p.info["control"]) as client:
                _stream_filter(fd_i, client)
                rep = client.advance(0.03, until_output=True)  # the first filter packet
                got = read_n(fd_i, rep["imu"])
                assert got and rep["quiet"] > 0.032  # the next one starts at 0.032
                req = dxl.read(1, 36, 4)
                if merged:
                    os.write(fd_d, req)
                    rep = client.advance(0.04, dxl=[[0.032, len(req)]], state_at=0.032)
                    at = rep["state_at"]
                else:
                    at = client.advance(0.032, until_output=True)["state"]
                    os.write(fd_d, req)
                    rep = client.advance(0.04, dxl=[[0.032, len(req)]])
                runs.append((at, read_n(fd_d, rep["dxl"]), read_n(fd_i, rep["imu"]), rep["state"]))
                client.request(op="stop")
            os.close(fd_d)
            os.close(fd_i)
    assert runs[0] == runs[1]
    assert len(runs[0][1]) == 10 and len(runs[0][2]) > 0


def _exchange(binary: bool) -> list[dict]:
    """A run of the lockstep runner's kinds of advance (until output, state "at_t",
    state_at, bus and IMU chunks, a JSON request between), every answer kept."""
    replies = []
    with SimHwProcess(["--lockstep", "--seed", "6", "--theta0-deg", "2,-1"], fork=True) as p:
        fd_d, fd_i = open_raw(p.info["dynamixel"]), open_raw(p.info["imu"])
        with LockstepClient(p.info["control"], binary=binary) as client:
            _stream_filter(fd_i, client)
            t = 0.02
            for k in range(40):
                req = dxl.bulk_read([(1, 36, 8), (2, 36, 8)]) if k % 2 else b""
                os.write(fd_d, req)
                rep = client.advance(
                    t + 0.004, dxl=[[t, len(req)]], until_output=True, state="at_t"
                )
                replies.append(rep)
                read_n(fd_d, rep["dxl"]), read_n(fd_i, rep["imu"])
                t = rep["t"]
                if rep["quiet"] > t + 0.004:  # the runner's skipped advance
                    rep = client.advance(t + 0.008, state_at=t + 0.004, until_output=True)
                    replies.append(rep)
                    read_n(fd_d, rep["dxl"]), read_n(fd_i, rep["imu"])
                    t = rep["t"]
                replies.append(client.request(op="state")["state"])
            with pytest.raises(RuntimeError, match="output arrives before"):
                os.write(fd_d, dxl.ping(1))
                client.advance(t + 0.01, dxl=[[t, 6]], state_at=t + 0.005)
            client.request(op="stop")
        os.close(fd_d)
        os.close(fd_i)
    return replies


def test_binary_advances_answer_as_json_ones() -> None:
    """The runner's binary frames carry the same request and the same answer, number for
    number; their snapshots hold t, state, wheel_xy, fallen, lifted_off and slipped."""
    as_json, as_binary = _exchange(False), _exchange(True)
    assert len(as_json) == len(as_binary) > 40
    brief = {"t", "state", "wheel_xy", "fallen", "lifted_off", "slipped"}
    for j, b in zip(as_json, as_binary, strict=True):
        for key in ("state", "state_at"):
            if key in j and "quiet" in j:  # an advance's snapshots: the brief fields
                j[key] = {k: v for k, v in j[key].items() if k in brief}
        assert b == j
    assert any("state_at" in r for r in as_binary) and any("state" in r for r in as_binary)


def test_state_at_refuses_a_time_after_output() -> None:
    with SimHwProcess(["--lockstep"]) as p:
        fd = open_raw(p.info["dynamixel"])
        with LockstepClient(p.info["control"]) as client:
            os.write(fd, dxl.ping(1))
            client.advance(0.0, dxl=[[0.0, 6]])  # the status arrives at ~0.6 ms
            with pytest.raises(RuntimeError, match="output arrives before"):
                client.advance(0.01, state_at=0.005)
        os.close(fd)


def test_quiet_is_a_lower_bound_on_the_next_output() -> None:
    e = Engine(EngineConfig(seed=1))
    for cmd in (mip.filter_message_format([(0x05, 3)]), mip.stream_enable(0x03), mip.resume()):
        e.feed_imu(cmd, start=e.t)
        e.advance_to(e.t + 0.005)
    for k in range(200):
        if k % 7 == 0:
            e.feed_dxl(dxl.bulk_read([(1, 36, 2), (2, 36, 2)]), start=e.t)
        e.take_dxl(), e.take_imu()
        quiet = e.quiet_until()
        assert quiet > e.t
        t = e.advance_until_output(e.t + 0.01)
        if e.dxl_link.next_output_time() <= t or e.imu_link.next_output_time() <= t:
            first = min(e.dxl_link.next_output_time(), e.imu_link.next_output_time())
            assert first >= quiet
        e.advance_to(t + (k % 3) * 1e-4)


def test_next_release_is_the_end_of_the_burst() -> None:
    """Real time releases a burst of output when its last byte has arrived (as lockstep
    gives it to the client): the two statuses of a BULK_READ go out together."""
    e = Engine(EngineConfig(return_delay_value=0))
    request = dxl.bulk_read([(1, 36, 4), (2, 36, 4)])
    e.feed_dxl(request, start=0.001)
    end = 0.001 + len(request) * 10e-6  # 1 Mbps: 10 us a byte
    e.advance_to(end + 1e-9)
    assert e.next_release_time() == pytest.approx(end + 2 * 10 * 10e-6, abs=1e-9)
    e.advance_to(e.next_release_time())
    assert len(e.take_dxl()) == 20
    assert e.next_release_time() > 0.002  # nothing queued: at most the next grid steps


# -- the control socket under bad requests, hang-ups and signals


def _raw_client(path: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5.0)
    s.connect(path)
    return s


def _answer(s: socket.socket, line: bytes) -> dict:
    s.sendall(line)
    buf = b""
    while not buf.endswith(b"\n"):
        chunk = s.recv(65536)
        assert chunk, "the sim closed the connection"
        buf += chunk
    return json.loads(buf)


BAD_REQUESTS = [
    b"[1]",
    b"null",
    b'"advance"',
    b"3",
    b"{not json",
    b'{"op": "nonsense"}',
    b'{"op": "advance"}',
    b'{"op": "advance", "t": "1"}',
    b'{"op": "advance", "t": null}',
    b'{"op": "advance", "t": -1}',
    b'{"op": "advance", "t": 1e9}',  # more than MAX_ADVANCE_S at once
    b'{"op": "advance", "t": 0.1, "dxl": {"a": 1}}',
    b'{"op": "advance", "t": 0.1, "dxl": [[0.0]]}',
    b'{"op": "advance", "t": 0.1, "dxl": [[0.0, -5]]}',
    b'{"op": "advance", "t": 0.1, "dxl": 99999999}',
    b'{"op": "advance", "t": 0.1, "imu": [["x", 1]]}',
    b'{"op": "advance", "t": 0.1, "state_at": 5}',
    b'{"op": "fault", "kind": "servo_mute", "id": 9}',  # no servo 9
    b'{"op": "fault", "kind": 3}',
    b'{"op": "fault", "kind": "imu_mute", "t": "soon"}',
]


def test_bad_requests_get_error_replies_and_the_sim_goes_on() -> None:
    with SimHwProcess(["--lockstep"]) as p:
        s = _raw_client(p.info["control"])
        for line in BAD_REQUESTS:
            rep = _answer(s, line + b"\n")
            assert rep["ok"] is False and rep["error"], line
        rep = _answer(s, b'{"op": "advance", "t": 0.01}\n')  # nothing above moved time
        assert rep["ok"] and rep["t"] == 0.01 and rep["state"]["t"] == 0.01
        s.close()
        assert p.proc.poll() is None


def test_an_endless_line_is_refused_and_the_next_client_served() -> None:
    with SimHwProcess(["--lockstep"]) as p:
        s = _raw_client(p.info["control"])
        rep = _answer(s, b"x" * (MAX_REQUEST_BYTES + 10))  # no newline, ever
        assert rep["ok"] is False and "at most" in rep["error"]
        assert s.recv(10) == b""  # and the connection is closed
        with LockstepClient(p.info["control"]) as client:
            assert client.request(op="state")["t"] == 0.0


def test_a_client_hanging_up_mid_request_leaves_the_sim_serving() -> None:
    with SimHwProcess(["--lockstep"]) as p:
        s = _raw_client(p.info["control"])
        s.sendall(b'{"op": "advance", "t": 0.5}\n')
        s.close()  # before the answer: the sim's send fails
        time.sleep(0.3)
        assert p.proc.poll() is None
        with LockstepClient(p.info["control"]) as client:
            assert client.request(op="state")["t"] == 0.5  # the advance happened
        assert p.close() == 0


def test_sigterm_ends_a_request_that_waits() -> None:
    """An advance that announces bytes the client never writes waits up to 5 s for them;
    SIGTERM ends it (and the process, status 0) at once rather than after the wait."""
    with SimHwProcess(["--lockstep"]) as p:
        s = _raw_client(p.info["control"])
        s.sendall(b'{"op": "advance", "t": 0.1, "dxl": 100}\n')
        time.sleep(0.2)  # the sim is now waiting for the 100 bytes
        t0 = time.monotonic()
        p.proc.send_signal(signal.SIGTERM)
        assert p.proc.wait(3.0) == 0
        # the loaded machine may be slow to schedule the child: 1 s is far below the 5 s wait
        assert time.monotonic() - t0 < 1.0
        s.close()


def test_control_path_that_is_not_a_socket_is_refused(tmp_path) -> None:
    victim = tmp_path / "precious.txt"
    victim.write_text("keep me")
    with pytest.raises(RuntimeError, match="not a socket"):
        SimHwProcess(["--lockstep", "--control", str(victim)], fork=True)
    assert victim.read_text() == "keep me"
    with pytest.raises(RuntimeError, match="does not exist"):
        SimHwProcess(["--lockstep", "--control", str(tmp_path / "no" / "s.sock")], fork=True)
    # a socket left behind by a process that ended is replaced; a live one is refused
    stale = tmp_path / "stale.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(stale))
    dead.close()
    with SimHwProcess(["--lockstep", "--control", str(stale)], fork=True) as p:
        assert p.info["control"] == str(stale)
        with pytest.raises(RuntimeError, match="another process listens"):
            SimHwProcess(["--lockstep", "--control", str(stale)], fork=True)


# -- a fall is reported; a reset stands the robot up


def test_reset_upright_keeps_the_wheel_where_it_lies() -> None:
    e = Engine(EngineConfig(initial_state=(0.5, -0.3, 0.1, 0.2, 0, 0, 0, 0)))
    e.advance_to(1.5)  # no torque: it falls past 80 degrees and lies still
    assert e.fallen
    xy = e.snapshot()["wheel_xy"]
    e.reset_upright()
    snap = e.snapshot()
    assert not e.fallen and snap["state"][:2] == [0.0, 0.0] and snap["state"][4:] == [0.0] * 4
    # the same floor point: R (theta1 + phi1), r (theta2 + phi2), only rounding apart
    assert snap["wheel_xy"] == pytest.approx(xy, abs=1e-12)
    e.advance_to(1.6)  # upright at rest is an equilibrium: 0.1 s later it still stands
    assert not e.fallen and max(map(abs, e.state[:2])) < 1e-3


def test_a_fall_is_reported_and_reset_over_the_socket() -> None:
    with SimHwProcess(["--lockstep", "--theta0-deg", "30,0"]) as p:
        with LockstepClient(p.info["control"]) as client:
            assert client.advance(2.0)["state"]["fallen"]
            state = client.request(op="state")
            assert state["fell_at"] == 2.0 and state["state"]["fallen"]
            rep = client.request(op="reset")
            assert not rep["state"]["fallen"] and rep["state"]["state"][:2] == [0.0, 0.0]
            assert client.request(op="state")["fell_at"] is None
        err = p.stderr()
        assert "the robot fell at t = 2.000 s" in err and "upright again" in err
        assert err.count("fell") == 1  # said once, not at every request


def test_the_reset_signal_stands_it_up_in_real_time() -> None:
    with SimHwProcess(["--theta0-deg", "30,0"]) as p:
        deadline = time.monotonic() + 10.0  # it falls in about 0.6 s of (real) time
        while "fell at" not in p.stderr():
            assert time.monotonic() < deadline, p.stderr()
            time.sleep(0.05)
        p.proc.send_signal(signal.SIGUSR1)
        while "upright again" not in p.stderr():
            assert time.monotonic() < deadline, p.stderr()
            time.sleep(0.05)
        assert p.proc.poll() is None

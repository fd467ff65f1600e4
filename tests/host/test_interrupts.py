"""Nothing a run has done is lost, and children end with their parent (issue 18).

- the journal: whole lines only, a line cut short dropped, another campaign's refused
  (hypothesis: a journal cut at any byte reads back as a prefix of what was written);
- the lock file: a live owner refuses a second writer, a dead one's lock is taken over;
- ``omburo montecarlo --out`` stopped by SIGINT, SIGTERM or SIGKILL: the finished runs are in
  the journal, the message says how to resume, ``--resume`` finishes the campaign, and no pool
  worker (nor the resource tracker) outlives the parent;
- the device process (sim_hw/runtime/client.py, forked and as ``python -m``, in real time as ``run
  --clock realtime`` starts it) ends when its parent gets SIGINT, SIGTERM or SIGKILL.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from omburo.host.campaigns.journal import (
    Journal,
    JournalMismatchError,
    OutputBusyError,
    OutputLock,
    atomic_write_text,
    read_journal,
)

OMBURO = [sys.executable, "-m", "omburo.host.cli"]

# How long a child may take to notice its parent is gone and stop: the kernel's SIGTERM is
# immediate, the device process stops at its next loop turn, a pool worker in mid-run is
# interrupted at once. 10 s is generous for a loaded 2-core machine.
END_WITHIN_S = 10.0


def _children(pid: int) -> list[int]:
    """Direct children of ``pid`` (from /proc)."""
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(entry.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended


def _all_end(pids: list[int], within: float = END_WITHIN_S) -> list[int]:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        left = [p for p in pids if _alive(p)]
        if not left:
            return []
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


# ---- the journal and the lock ------------------------------------------------------------


def test_journal_keeps_runs_and_resumes(tmp_path: Path) -> None:
    path = tmp_path / "runs.jsonl"
    ident = {"command": "t", "seed": 1}
    with Journal(path, ident, resume=False) as j:
        j.add(0, {"x": 1.5})
        j.add(2, {"x": float("nan")})
    with Journal(path, ident, resume=True) as j:
        assert sorted(j.done) == [0, 2]
        j.add(1, {"x": 3})
    identity, records = read_journal(path)
    assert identity == ident and sorted(records) == [0, 1, 2]
    with pytest.raises(JournalMismatchError, match="seed"):
        Journal(path, {"command": "t", "seed": 2}, resume=True)


def test_journal_line_cut_short_is_dropped(tmp_path: Path) -> None:
    path = tmp_path / "runs.jsonl"
    with Journal(path, {"c": 1}, resume=False) as j:
        j.add(0, {"a": 1})
        j.add(1, {"a": 2})
    text = path.read_text()
    path.write_text(text[:-7])  # the process died while writing the last line
    assert sorted(read_journal(path)[1]) == [0]
    with Journal(path, {"c": 1}, resume=True) as j:  # and the resume rewrites it whole
        assert sorted(j.done) == [0]
    assert path.read_text().endswith("}\n")


@given(
    records=st.lists(
        st.dictionaries(st.text(max_size=5), st.integers() | st.floats(allow_nan=False)),
        max_size=6,
    ),
    cut=st.integers(min_value=0),
)
def test_journal_cut_anywhere_reads_a_prefix(
    tmp_path_factory: pytest.TempPathFactory, records: list[dict], cut: int
) -> None:
    path = tmp_path_factory.mktemp("j") / "runs.jsonl"
    with Journal(path, {"c": 0}, resume=False) as j:
        for i, r in enumerate(records):
            j.add(i, r)
    data = path.read_bytes()
    path.write_bytes(data[: cut % (len(data) + 1)])
    try:
        _, got = read_journal(path)
    except ValueError:  # only if the cut lands inside the identity line's JSON... never:
        raise AssertionError("a cut journal must read") from None
    assert sorted(got) == list(range(len(got)))  # a prefix
    assert all(got[i] == records[i] for i in got)


def test_atomic_write_leaves_old_or_new(tmp_path: Path) -> None:
    target = tmp_path / "summary.json"
    atomic_write_text(target, "old")
    assert target.read_text() == "old" and (target.stat().st_mode & 0o777) != 0o600
    atomic_write_text(target, "new")
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary left


def test_lock_refuses_a_live_owner_and_takes_a_dead_ones(tmp_path: Path) -> None:
    lock = tmp_path / "out" / ".omburo.lock"
    with OutputLock(tmp_path / "out"):
        assert lock.read_text().strip() == str(os.getpid())
    assert not lock.exists()
    lock.write_text(f"{os.getppid()}\n")  # a live process holds it
    with pytest.raises(OutputBusyError, match=str(os.getppid())):
        OutputLock(tmp_path / "out").acquire()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    lock.write_text(f"{dead}\n")  # its owner was killed outright
    with OutputLock(tmp_path / "out"):
        assert lock.read_text().strip() == str(os.getpid())


# ---- a campaign stopped by a signal ------------------------------------------------------

CAMPAIGN = ["montecarlo", "--runs", "12", "--duration", "1", "--workers", "2", "--seed", "5"]


def _start_campaign(out: Path) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [*OMBURO, *CAMPAIGN, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # Ctrl-C goes to the whole group: the terminal's way
    )
    journal = out / "runs.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if journal.exists() and len(journal.read_text().splitlines()) >= 3:
            return proc
        if proc.poll() is not None:
            pytest.fail(f"the campaign ended early: {proc.communicate()}")
        time.sleep(0.1)
    proc.kill()
    pytest.fail("no run finished within 120 s")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sig", "status"),
    [(signal.SIGINT, 130), (signal.SIGTERM, 128 + signal.SIGTERM), (signal.SIGKILL, None)],
)
def test_campaign_stopped_keeps_its_runs_and_its_children_end(
    tmp_path: Path, sig: int, status: int | None
) -> None:
    out = tmp_path / "mc"
    proc = _start_campaign(out)
    # the pool's workers (and the resource tracker, where one started): Python 3.11's pool
    # adds a worker only when none is idle, so short runs may all go to one of them
    kids = _children(proc.pid)
    assert len(kids) >= 1
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)  # as Ctrl-C: the parent and its workers at once
    else:
        os.kill(proc.pid, sig)
    _, stderr = proc.communicate(timeout=60)
    assert _all_end(kids) == [], "children outlived their parent"
    if status is not None:
        assert proc.returncode == status, stderr
        assert "Traceback" not in stderr, stderr
        assert "resume with: omburo montecarlo" in stderr and "--resume" in stderr, stderr
    else:
        assert proc.returncode == -signal.SIGKILL
    _, kept = read_journal(out / "runs.jsonl")
    assert len(kept) >= 2  # the runs finished before the signal are there, whole
    assert not (out / "montecarlo.json").exists()  # no summary pretending to be complete
    # the resume finishes it (a dead owner's lock is taken over) and runs only what is missing
    done = subprocess.run([*OMBURO, *CAMPAIGN, "--out", str(out), "--resume", "--json"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["runs"] == 12
    saved = json.loads((out / "montecarlo.json").read_text())
    assert [r["index"] for r in saved["runs"]] == list(range(12))
    assert not (out / ".omburo.lock").exists()


# ---- the device process ------------------------------------------------------------------

DEVICE_PARENT = textwrap.dedent(
    """
    import sys, time
    from omburo.sim_hw.runtime.client import SimHwProcess
    fork = sys.argv[1] == "fork"
    args = ["--lockstep"] if fork else []  # real time when started as python -m
    with SimHwProcess(args, fork=fork) as p:
        print(p.proc.pid, flush=True)
        time.sleep(120)
    """
)


@pytest.mark.parametrize("how", ["fork", "exec"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_device_process_ends_with_its_parent(how: str, sig: int) -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", DEVICE_PARENT, how], stdout=subprocess.PIPE, text=True
    )
    try:
        assert parent.stdout is not None
        line = parent.stdout.readline()
        assert line.strip(), "the device process did not start"
        child = int(line)
        assert _alive(child)
        parent.send_signal(sig)
        parent.wait(30)
        assert _all_end([child]) == [], f"the device process outlived a parent ended by {sig}"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_realtime_run_ends_its_device_process(tmp_path: Path, sig: int) -> None:
    """``run --clock realtime`` starts the device process (at real-time priority where it
    may): it ends with the run, whether the run is stopped or killed outright."""
    argv = ["run", "station-keeping", "--clock", "realtime", "--duration", "60"]
    proc = subprocess.Popen([*OMBURO, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path, start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not (kids := _children(proc.pid)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert kids, "the device process did not start"
        time.sleep(1.0)  # the run is under way
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)
        else:
            os.kill(proc.pid, sig)
        _, stderr = proc.communicate(timeout=30)
        assert _all_end(kids) == [], "the device process outlived the run"
        if sig != signal.SIGKILL:
            assert proc.returncode == 128 + sig, stderr
            assert "Traceback" not in stderr and "interrupted" in stderr, stderr
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_monitor_flushes_its_log_on_sigterm_as_on_sigint(tmp_path: Path, sig: int) -> None:
    """The CSV log is closed (header and every frame on disk) and the summary printed."""
    master, slave = os.openpty()
    try:
        log = tmp_path / "log.csv"
        argv = [*OMBURO, "monitor", os.ttyname(slave), "--log", str(log)]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while not log.exists() and time.monotonic() < deadline:
            time.sleep(0.05)  # the log is open (its header still in the buffer)
        time.sleep(0.5)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "Traceback" not in err and "0 frames" in out, (out, err)
        assert log.read_text().startswith("t_s,app_state_name"), "the log lost its header"
    finally:
        os.close(master)
        os.close(slave)

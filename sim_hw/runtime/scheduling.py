"""Scheduling for real-time runs against the simulated devices, where it is permitted.

On a shared two-core machine, a 125 Hz client and the sim-hw process hold their timing
much better on CPUs of their own, under SCHED_FIFO (root, or CAP_SYS_NICE), with the
garbage collector frozen (measured: tests/bench/bench_fil.py, bench_sim_hw.py). The FIL
runner (host/targets/fil.py) and the sim-hw benchmark use this; a client of `omburo sim-hw` can do
the same for its own process with `chrt -f 50` and `taskset`. Nothing here is required:
each step that is not permitted is noted and skipped.
"""

from __future__ import annotations

import contextlib
import gc
import os
from collections.abc import Iterator


@contextlib.contextmanager
def realtime_scheduling(peer_pid: int, priority: int = 50) -> Iterator[list[str]]:
    """This process and the device process ``peer_pid`` on CPUs of their own, SCHED_FIFO
    ``priority`` for both, this process's garbage collector frozen and off (the device
    process freezes its own), as far as permitted; the notes say what was done or why not.
    This process's CPUs, policy and collector are put back afterwards."""
    notes: list[str] = []
    affinity = os.sched_getaffinity(0)
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    cpus = sorted(affinity)
    try:
        if len(cpus) >= 2:
            os.sched_setaffinity(0, {cpus[0]})
            os.sched_setaffinity(peer_pid, {cpus[-1]})
            notes.append(f"runner on CPU {cpus[0]}, device process on CPU {cpus[-1]}")
        else:
            notes.append("one CPU: runner and device process share it")
        for who, pid in (("runner", 0), ("device process", peer_pid)):
            try:
                os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
                notes.append(f"{who} SCHED_FIFO {priority}")
            except OSError as exc:  # EPERM without CAP_SYS_NICE / an RT budget
                notes.append(f"{who}: SCHED_FIFO not permitted ({exc.strerror}), normal")
        gc.collect()
        gc.freeze()
        gc.disable()
        notes.append("runner's GC frozen and off")
        yield notes
    finally:
        gc.enable()
        gc.unfreeze()
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)
        os.sched_setaffinity(0, affinity)

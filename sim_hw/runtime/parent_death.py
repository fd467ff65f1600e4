"""A child process that ends with its parent, even a parent killed outright (SIGKILL).

On Linux the kernel does it: ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` (prctl(2)) sends the child
SIGTERM when the thread that created it exits, and every program here stops cleanly on
SIGTERM. Elsewhere a daemon thread watches the parent's pid. Used by the device process
(sim_hw/runtime/client.py, both when forked and when started as ``python -m``) and by the campaigns'
pool workers (host/campaigns/executor.py); docs/reliability.md lists who ends when.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1
"""linux/prctl.h: the signal this process gets when its parent dies."""

POLL_S = 0.5
"""Where prctl is missing: how often the watching thread looks at the parent's pid."""


def _load_prctl() -> ctypes._CFuncPtr | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None
    fn = libc.prctl
    fn.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    fn.restype = ctypes.c_int
    return fn


# loaded here, in the parent: a child between fork and exec then only calls into libc
_PRCTL = _load_prctl()


def end_with_parent(parent: int, sig: int = signal.SIGTERM) -> None:
    """Arrange that this process gets ``sig`` when process ``parent`` dies.

    Parameters
    ----------
    parent : int
        The pid of the parent this process must not outlive (``os.getpid()`` of the parent,
        taken before the fork: if it is already gone, ``sig`` comes at once).
    sig : int
        The signal to get (default SIGTERM: the programs' clean stop).
    """
    if _PRCTL is not None and _PRCTL(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0:
        if os.getppid() != parent:  # the parent died before the prctl: nobody will tell us
            os.kill(os.getpid(), sig)
        return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(POLL_S)
        os.kill(os.getpid(), sig)

    threading.Thread(target=watch, name="end-with-parent", daemon=True).start()

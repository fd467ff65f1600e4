"""A pytest plugin for ``make mutation``: which test runs which line of one module.

Loaded with ``-p linemap`` (tests/mutation on ``PYTHONPATH``) by run_mutation.py, which sets
``MUTATION_TRACE_FILE`` (the module's absolute path) and ``MUTATION_TRACE_OUT`` (a JSON file).
While each test's setup, call and teardown run, a trace function notes the lines of that one
file that execute; the JSON maps each line (1-based) to the tests that ran it, gives each
test's duration, and lists the modules the session imported (the runner imports the
third-party ones once before it forks a run per mutant).

A line run only at import (a constant, a default argument, a decorator) is in no test's set:
the runner runs every test of the module for a mutant there.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from types import FrameType
from typing import Any

import pytest

TARGET = os.path.realpath(os.environ.get("MUTATION_TRACE_FILE", ""))
OUT = os.environ.get("MUTATION_TRACE_OUT", "")

_lines: dict[int, set[str]] = defaultdict(set)
_durations: dict[str, float] = {}
_failed: list[str] = []
_current: list[str] = []  # the test whose lines are being noted
_real: dict[str, bool] = {}  # co_filename -> is the target (realpath once per file)


def _is_target(filename: str) -> bool:
    hit = _real.get(filename)
    if hit is None:
        hit = _real[filename] = os.path.realpath(filename) == TARGET
    return hit


def _local(frame: FrameType, event: str, arg: Any) -> Any:
    if event == "line" and _current:
        _lines[frame.f_lineno].add(_current[0])
    return _local


def _global(frame: FrameType, event: str, arg: Any) -> Any:
    if event == "call" and _is_target(frame.f_code.co_filename):
        if _current:
            _lines[frame.f_lineno].add(_current[0])
        return _local
    return None


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Any:
    _current[:] = [item.nodeid]
    start = time.perf_counter()
    sys.settrace(_global)
    threading.settrace(_global)
    try:
        yield
    finally:
        sys.settrace(None)
        threading.settrace(None)  # type: ignore[arg-type]
        _durations[item.nodeid] = time.perf_counter() - start
        _current.clear()


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.failed:
        _failed.append(report.nodeid)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if not OUT:
        return
    data = {
        "lines": {str(k): sorted(v) for k, v in sorted(_lines.items())},
        "durations": _durations,
        "failed": sorted(set(_failed)),
        "modules": sorted(sys.modules),
    }
    Path(OUT).write_text(json.dumps(data))

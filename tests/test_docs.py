"""Docs that stay true (issue 16).

- Every block in README.md and docs/*.md that a ``<!-- runnable -->`` line precedes (```sh or
  ```python) runs, in a scratch folder, and succeeds. Only cheap commands are marked. The
  blocks a ``<!-- runnable realtime -->`` line precedes are one program per doc, run in
  their order as written (a device process in real time and its clients, docs/sim-hw.md),
  marked ``realtime``. The scratch folder stands for the checkout's: ``.venv`` in it is the
  environment running the tests.
- Every figure quoted from docs/benchmarks.md carries the metric it quotes,
  ``VALUE<!-- bench: METRIC -->`` (METRIC: the first cell of the benchmark's row; the marker
  is invisible when rendered), and VALUE is one of that row's figures (a cell, or a part of a
  cell split at " / ").
- docs/logs.md lists the CSV columns host/experiments/logs.py writes, in order.
- Every subcommand's ``--help`` has a description.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BENCH = ROOT / "docs" / "benchmarks.md"
RUNNABLE = re.compile(r"<!-- runnable( realtime)? -->\n```(sh|python)\n(.*?)```", re.S)
QUOTE = re.compile(r"([0-9][0-9.,]*)<!-- bench: (.+?) -->", re.S)


def _blocks() -> list[tuple[str, str, str, bool]]:
    out = []
    for doc in DOCS:
        together: list[str] = []
        for k, m in enumerate(RUNNABLE.finditer(doc.read_text())):
            if m.group(1):
                assert m.group(2) == "python", f"{doc.name}: realtime blocks are python"
                together.append(m.group(3))
            else:
                out.append((f"{doc.relative_to(ROOT)}#{k}", m.group(2), m.group(3), False))
        if together:
            out.append((f"{doc.relative_to(ROOT)}#realtime", "python", "".join(together), True))
    return out


BLOCKS = _blocks()


def test_there_are_runnable_blocks() -> None:
    assert len(BLOCKS) >= 3, BLOCKS
    assert any(b[0] == "docs/sim-hw.md#realtime" for b in BLOCKS)  # issue 28


@pytest.mark.parametrize(
    "where, lang, code",
    [pytest.param(*b[:3], marks=[pytest.mark.realtime] if b[3] else []) for b in BLOCKS],
    ids=[b[0] for b in BLOCKS],
)
def test_runnable_block_runs(where: str, lang: str, code: str, tmp_path: Path) -> None:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    (tmp_path / ".venv").symlink_to(Path(sys.prefix))  # `.venv/bin/omburo` as in a checkout
    cmd = ["bash", "-euo", "pipefail", "-c", code] if lang == "sh" else [sys.executable, "-c", code]
    # its own session: what a failed block started (a device process) is ended with it; its
    # output in files, not pipes, which such a process would hold open after the block ended
    with open(tmp_path / "stdout", "w+") as out, open(tmp_path / "stderr", "w+") as err:
        proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=out, stderr=err,
                                start_new_session=True)  # fmt: skip
        try:
            proc.wait(timeout=300)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        out.seek(0)
        err.seek(0)
        assert proc.returncode == 0, f"{where}:\n{code}\n{out.read()}\n{err.read()}"


def _bench_rows() -> dict[str, list[str]]:
    rows: dict[str, list[str]] = {}
    for line in BENCH.read_text().splitlines():
        if line.startswith("|") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            assert cells[0] not in rows or rows[cells[0]] == cells[1:], f"two rows {cells[0]!r}"
            rows[cells[0]] = cells[1:]
    return rows


def _figures(cells: list[str]) -> set[str]:
    return {part.strip() for cell in cells for part in cell.split(" / ")}


def test_figures_quoted_from_benchmarks_match_it() -> None:
    rows = _bench_rows()
    quoted = 0
    for doc in DOCS:
        if doc == BENCH:
            continue
        for m in QUOTE.finditer(doc.read_text()):
            value, metric = m.group(1).replace(",", "").rstrip("."), " ".join(m.group(2).split())
            assert metric in rows, f"{doc.name}: no benchmark row {metric!r}"
            assert value in _figures(rows[metric]), (
                f"{doc.name}: {value} for {metric!r}, benchmarks.md has {rows[metric]}"
            )
            quoted += 1
    assert quoted >= 20  # docs/avr.md and docs/campaigns.md quote them


def test_logs_md_lists_the_csv_columns() -> None:
    from omburo.host.experiments.logs import LOG_FIELDS

    text = (ROOT / "docs" / "logs.md").read_text()
    section = text.split("## CSV columns", 1)[1].split("\n## ", 1)[0]
    listed = re.findall(r"^\| `([^`]+)` \|", section, re.M)
    assert listed == list(LOG_FIELDS)


def test_every_help_has_a_description() -> None:
    import argparse

    from omburo.host.cli import build_parser

    def walk(p: argparse.ArgumentParser, name: str) -> None:
        assert p.description, f"`{name} --help` has no description"
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub, child in action.choices.items():
                    walk(child, f"{name} {sub}")

    walk(build_parser(), "omburo")


def test_a_bench_run_without_a_campaign_report_keeps_the_campaigns_counts(tmp_path) -> None:
    """`make fuzz-long`'s report lives in build/ (a new clone has none): `make bench` then
    carries the last campaign's section over, said so, instead of dropping the 10 million
    counts issue 17 asks to see in the benchmark; twice carried is still the same text."""
    sys.path.insert(0, str(ROOT / "tests" / "bench"))
    try:
        import run_all
    finally:
        sys.path.remove(str(ROOT / "tests" / "bench"))
    section = run_all.carried_campaign(BENCH)
    assert section is not None, "docs/benchmarks.md has no fuzzing campaign section"
    assert run_all.CARRIED in section
    counts = re.findall(r"^\| fuzz_(\w+) campaign executions \| (\d+) ", section, re.M)
    assert {name for name, _ in counts} >= {"app", "command", "dxl", "mip"}
    again = tmp_path / "benchmarks.md"
    again.write_text(f"# Benchmarks\n\n{section}\n### bench_later.py\n")
    assert run_all.carried_campaign(again) == section
    assert run_all.carried_campaign(tmp_path / "none.md") is None


def test_fidelity_md_quotes_what_its_commands_stored() -> None:
    """docs/fidelity.md quotes its figures from docs/benchmarks.md's fidelity section (the
    test above checks each quote against its row); that section must be exactly what
    tests/bench/bench_fidelity.py renders from the JSON its commands wrote into
    docs/fidelity/, so a row edited by hand or a JSON run again without --write fails
    here, and the page must quote from it throughout (a table left unquoted fails the
    count: it has some 150 figures from these runs)."""
    sys.path.insert(0, str(ROOT / "tests" / "bench"))
    try:
        import bench_fidelity
    finally:
        sys.path.remove(str(ROOT / "tests" / "bench"))
    text = BENCH.read_text()
    start = text.find(bench_fidelity.HEADING)
    assert start >= 0, "docs/benchmarks.md has no fidelity section (bench_fidelity.py --write)"
    end = text.find("\n### ", start + 1)
    kept = text[start:] if end < 0 else text[start : end + 1]
    assert kept.strip() == bench_fidelity.section().strip()
    page = (ROOT / "docs" / "fidelity.md").read_text()
    quoted = [m.group(2) for m in QUOTE.finditer(page)]
    assert len(quoted) >= 100
    assert all(" ".join(q.split()) in kept for q in quoted)

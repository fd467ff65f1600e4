"""The ``omburo`` command line: one entry point, a subcommand per job.

Every subcommand that reports numbers takes ``--json`` and then prints exactly one JSON object
on stdout (progress and messages go to stderr). A subcommand registers itself with a
``register(subparsers)`` function in its own module; this file only lists the modules.
"""

from __future__ import annotations

import _thread
import argparse
import importlib
import importlib.metadata
import json
import logging
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn

import numpy as np

from omburo.host.campaigns.journal import Journal, OutputLock
from omburo.sim_hw.ffi.extensions import StaleExtensionError

# Modules that contribute subcommands, each with register(subparsers) -> None.
COMMAND_MODULES: tuple[str, ...] = (
    "omburo.host.cli.plant",
    "omburo.host.cli.design",
    "omburo.host.cli.simhw",
    "omburo.host.cli.sil",
    "omburo.host.cli.run",
    "omburo.host.cli.demo",
    "omburo.host.cli.montecarlo",
    "omburo.host.cli.monitor",
    "omburo.host.cli.faults",
    "omburo.host.cli.sketch",
    "omburo.host.cli.virtual_board",
    "omburo.host.cli.param",
    "omburo.host.cli.fidelity",
    "omburo.host.cli.compare",
    "omburo.host.cli.identify",
)


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (or SIGHUP) turned into an exception, so that it unwinds like Ctrl-C: logs are
    flushed, campaigns keep what they finished, children are ended (docs/reliability.md)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


REDELIVER_S = 10.0
"""A SIGTERM whose exception was swallowed (raised inside an at-fork hook, a ``__del__``:
"Exception ignored in ...") is delivered again after this long, until someone handles it."""

_handled = threading.Event()
_redelivering: list[threading.Thread] = []


def interrupt_status(exc: KeyboardInterrupt) -> int:
    """The exit status of a run ended by a signal: 128 + its number (130 for Ctrl-C)."""
    _handled.set()
    return 128 + (exc.signum if isinstance(exc, Terminated) else signal.SIGINT)


def interrupt_name(exc: KeyboardInterrupt) -> str:
    """``SIGINT`` (Ctrl-C) or the name of the signal a ``Terminated`` stands for."""
    return str(exc) if isinstance(exc, Terminated) else "SIGINT"


def _redeliver(signum: int) -> None:
    while not _handled.wait(REDELIVER_S):
        _thread.interrupt_main(signum)  # runs _raise_terminated again, in the main thread


def _raise_terminated(signum: int, frame: FrameType | None) -> NoReturn:
    if not _redelivering:
        t = threading.Thread(target=_redeliver, args=(signum,), name="redeliver", daemon=True)
        _redelivering.append(t)
        t.start()
    raise Terminated(signum)


class OneLineParser(argparse.ArgumentParser):
    """Bad input: one line naming the option (argparse's own message), exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message}\n")

    def add_subparsers(self, **kwargs: Any) -> Any:
        """Subcommands whose ``--help`` opens with a description: their one-line help when
        they have none of their own (subcommands of subcommands too: they are of this class)."""
        kwargs.setdefault("parser_class", OneLineParser)
        commands = super().add_subparsers(**kwargs)
        add_parser = commands.add_parser

        def add_described(name: str, **options: Any) -> argparse.ArgumentParser:
            text = options.get("help")
            if not options.get("description") and text:
                options["description"] = str(text)[:1].upper() + str(text)[1:] + "."
            return add_parser(name, **options)

        commands.add_parser = add_described
        return commands


# ----------------------------------------------------------------------------------------
# Shared option types: every command takes its seeds, durations, paths and bit rates through
# these, so the same bad value gets the same one-line refusal everywhere. argparse prefixes
# the message with "argument --OPTION:", which names the option.

SEED_MAX = 2**32 - 1
"""Seeds are what numpy's SeedSequence and the devices' generators take as one 32-bit word."""

DURATION_MIN_S = 0.1
"""The shortest run: below about a dozen control steps (8 ms each) no metric means anything."""

DURATION_MAX_S = 86_400.0
"""The longest run: one day of robot time (10.8 million control steps); beyond is a typo."""

BAUD_MIN = 50
"""The slowest standard termios rate (B50)."""

BAUD_MAX = 2_000_000
"""The fastest an ATmega2560 USART runs at 16 MHz: UBRR = f / (8 baud) - 1 with U2X
(docs/avr.md, "Baud rates"), so UBRR 0 is f / 8 = 2 Mbit/s."""


def integer(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """An option type: a decimal integer in [low, high] (either bound may be open)."""

    def parse(text: str) -> int:
        try:
            if "_" in text:  # Python's int() takes "1_000"; a command line should not
                raise ValueError(text)
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if (low is not None and value < low) or (high is not None and value > high):
            if high is None:
                what = f"an integer >= {low}"
            elif low is None:
                what = f"an integer <= {high}"
            else:
                what = f"an integer in [{low}, {high}]"
            raise argparse.ArgumentTypeError(f"{what}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def number(
    low: float = -math.inf, high: float = math.inf, low_open: bool = False
) -> Callable[[str], float]:
    """An option type: a finite number in [low, high] (``low_open``: strictly above low)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"a finite number, got {text!r}")
        if value > high or value < low or (low_open and value == low):
            bracket = "(" if low_open else "["
            raise argparse.ArgumentTypeError(f"a number in {bracket}{low:g}, {high:g}], got {text}")
        return value

    parse.__name__ = "number"
    return parse


seed = integer(0, SEED_MAX)
"""An option type: a seed, an integer in [0, 2**32 - 1]."""

count = integer(1)
"""An option type: a count of runs or workers, at least 1."""

index = integer(0)
"""An option type: an index, at least 0."""

baud = integer(BAUD_MIN, BAUD_MAX)
"""An option type: a serial bit rate the Mega (and termios) can run at."""


def scheduler_address(text: str) -> str:
    """An option type: a Dask scheduler address, ``[PROTOCOL://]HOST:PORT``."""
    from urllib.parse import urlsplit

    url = urlsplit(text if "://" in text else f"tcp://{text}")
    try:
        port = url.port
    except ValueError:
        port = None
    if url.scheme not in ("tcp", "tls", "ws", "wss", "ucx") or not url.hostname or not port:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a scheduler address (e.g. tcp://10.0.0.5:8786)"
        )
    return text


def seconds(text: str) -> float:
    """An option type: a run's duration in seconds, in [DURATION_MIN_S, DURATION_MAX_S]."""
    return number(DURATION_MIN_S, DURATION_MAX_S)(text)


def _nearest_existing(path: Path) -> Path:
    probe = path.absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe


def _writable_under(path: Path) -> None:
    """What would be created at ``path`` can be: its nearest existing ancestor is a folder
    this user may write to (``FILE/x`` and ``/proc/x`` are refused here, before any work)."""
    base = _nearest_existing(path.parent)
    if not base.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: {base} is not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{path}: cannot write in {base}")


def output_file(text: str) -> Path:
    """An option type: a file to write (its folders are made); never a folder."""
    if not text:
        raise argparse.ArgumentTypeError("an empty path")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a folder, not a file")
    if path.exists() and not os.access(path, os.W_OK):
        raise argparse.ArgumentTypeError(f"{path}: not writable")
    _writable_under(path)
    return path


def output_dir(text: str) -> Path:
    """An option type: a folder to write into (made if missing); never a file."""
    if not text:
        raise argparse.ArgumentTypeError("an empty path")
    path = Path(text)
    if path.exists():
        if not path.is_dir():
            raise argparse.ArgumentTypeError(f"{path} is not a folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise argparse.ArgumentTypeError(f"{path}: cannot write in it")
        return path
    _writable_under(path)
    return path


def existing_file(text: str) -> Path:
    """An option type: a file that exists and can be read."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{path}: no such file")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{path} is not a file")
    if not os.access(path, os.R_OK):
        raise argparse.ArgumentTypeError(f"{path}: not readable")
    return path


def existing_path(text: str) -> Path:
    """An option type: a file or folder that exists (a sketch is either)."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{path}: no such file or folder")
    return path


def journaled(
    out: Path | None,
    journal_name: str,
    identity: dict[str, Any],
    resume: bool,
    campaign: Callable[[Journal | None], int],
) -> int:
    """Run ``campaign(journal)`` holding ``out``'s lock, with its journal open.

    The one way ``faults`` and ``montecarlo`` write into ``--out``: another campaign writing
    there, or a journal of another campaign under ``--resume``, is refused in one line.

    Parameters
    ----------
    out : Path or None
        The ``--out`` folder; None runs ``campaign(None)`` with nothing written.
    journal_name : str
        The journal's file name in ``out``.
    identity : dict
        What makes two campaigns the same (host/campaigns/journal.py, Journal).
    resume : bool
        ``--resume``: keep the journal's finished entries.
    campaign : callable
        Runs the campaign with the journal (or None) and returns the exit status.

    Returns
    -------
    int
        The campaign's exit status.
    """
    if resume and out is None:
        raise UsageError("--resume needs --out DIR (the folder of the campaign to finish)")
    if out is None:
        return campaign(None)
    try:
        lock = OutputLock(out)
        lock.acquire()
    except ValueError as exc:  # another campaign writes there
        raise UsageError(f"--out {exc}") from None
    try:
        try:
            journal = Journal(out / journal_name, identity, resume)
        except ValueError as exc:  # another campaign's journal, or not a journal
            raise UsageError(f"--resume: {exc}") from None
        with journal:
            return campaign(journal)
    finally:
        lock.release()


def to_jsonable(value: Any) -> Any:
    """numpy arrays, complex numbers and non-finite floats into plain JSON values."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if isinstance(value, complex):
        return {"re": to_jsonable(value.real), "im": to_jsonable(value.imag)}
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def emit(result: dict[str, Any], as_json: bool, text: Callable[[dict[str, Any]], str]) -> None:
    """Print a result: one JSON object, or the human-readable text made by ``text``."""
    if as_json:
        json.dump(to_jsonable(result), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(text(result).rstrip("\n") + "\n")
    sys.stdout.flush()


def version() -> str:
    """The installed distribution's version (pyproject.toml), or "unknown" outside an install."""
    try:
        return importlib.metadata.version("omburo")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def configure_logging(quiet: bool, verbose: bool) -> None:
    """Progress and diagnostics on stderr through ``logging``; results stay on stdout.

    Parameters
    ----------
    quiet : bool
        Only warnings and errors.
    verbose : bool
        Everything down to DEBUG.
    """
    level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
    logging.basicConfig(level=level, format="omburo: %(message)s", stream=sys.stderr, force=True)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="omburo",
        description="OmBURo firmware-in-the-loop toolkit: plant, gains, firmware, experiments.",
    )
    parser.add_argument("--version", action="version", version=f"omburo {version()}")
    noise = parser.add_mutually_exclusive_group()
    noise.add_argument(
        "-q", "--quiet", action="store_true", help="only results and errors (no progress, no notes)"
    )
    noise.add_argument(
        "-v", "--verbose", action="store_true", help="diagnostics too (logging level DEBUG)"
    )
    sub = parser.add_subparsers(
        dest="command", metavar="COMMAND", required=True, parser_class=OneLineParser
    )
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, run the subcommand, and turn what can go wrong into one line.

    Bad input: one line naming the option, exit status 2. Ctrl-C: 130; SIGTERM, SIGHUP:
    128 + the signal's number, after the same unwinding as Ctrl-C (docs/reliability.md).
    """
    previous = {}
    if argv is None:  # the command itself (in-process callers keep their own handlers)
        for sig in (signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, _raise_terminated)
    try:
        return _main(argv)
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM outside a command's own handling
        print(f"omburo: interrupted ({interrupt_name(exc)})", file=sys.stderr)
        return interrupt_status(exc)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _main(argv: Sequence[str] | None) -> int:
    try:
        parser = build_parser()  # imports the compiled C (sim_hw/ffi/extensions.py checks it)
    except StaleExtensionError as exc:
        print(f"omburo: {exc}", file=sys.stderr)
        return 2
    # after build_parser: it imports the compiled C, whose refusal is handled above
    from omburo.sim_hw.runtime.client import SimHwStartError

    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) or a refused option (2)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    configure_logging(args.quiet, args.verbose)
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"omburo {args.command}: {exc}", file=sys.stderr)
        return 2
    except StaleExtensionError as exc:  # the C changed and could not be compiled again
        print(f"omburo {args.command}: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # a model or design input was refused, with its reason
        print(f"omburo {args.command}: {exc}", file=sys.stderr)
        return 2
    except SimHwStartError as exc:  # the device process could not start: its own words
        lines = str(exc).strip().splitlines()
        said = lines[0] if len(lines) == 1 else f"sim-hw did not start: {lines[-1]}"
        print(f"omburo {args.command}: {said}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # the reader went away (e.g. `| head`): not an error of ours
        sys.stderr.close()
        return 0
    except OSError as exc:  # a full disk, a folder gone meanwhile: one line with its path
        print(f"omburo {args.command}: {exc}", file=sys.stderr)
        return 1

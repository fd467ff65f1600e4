"""``omburo sil``: ``omburo run --target sil``, software-in-the-loop (the C core against the
nonlinear plant in lockstep) under the same experiment names, options, output and exit
status as every other target (host/cli/run.py)."""

from __future__ import annotations

import argparse
from typing import Any, cast

from omburo.host.cli.run import add_run_arguments

# run's options that choose or configure another target: hidden here, the target is sil
OTHER_TARGETS = ("target", "clock", "link", "elf", "robot", "board_port", "dxl_port", "imu_port")


class _SilOptions:
    """The sil command's parser as ``add_run_arguments`` fills it: each option is run's, but
    the other targets' are hidden and ``--target`` takes sil alone (through the Action that
    ``add_argument`` returns, not argparse's private list of them)."""

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        action = self.parser.add_argument(*args, **kwargs)
        if action.dest in OTHER_TARGETS:
            action.help = argparse.SUPPRESS
            if action.dest == "target":
                action.choices = ["sil"]
        return action

    def __getattr__(self, name: str) -> Any:
        return getattr(self.parser, name)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "sil",
        help="omburo run --target sil: the C core alone against the nonlinear plant",
        description="The same as `omburo run EXPERIMENT --target sil` (the experiments, "
        "options, output and exit status of `omburo run`): the firmware's C core against the "
        "nonlinear plant in lockstep, the ideal robot (no device models). `--no-pi` switches "
        "the PI bias compensator off (Section IV-B: the biased robot drifts, and the circle "
        "criterion says so). Exit status 0 when every criterion held, 1 when one did not.",
    )
    add_run_arguments(cast(argparse.ArgumentParser, _SilOptions(p)))
    p.set_defaults(target="sil")

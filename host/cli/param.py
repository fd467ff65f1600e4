"""``omburo param list|get|set|save|reset|load PORT``: the board's parameters (docs/parameters.md).

Talks to the firmware on its telemetry port (a Mega's USB serial, the virtual board's
telemetry pty, or the host build's on ``omburo run --target host --clock realtime
--telemetry-pty``) with the PARAM_* commands (firmware/app/params.h), one request and one
reply at a time (host/firmware/params.py). Values are the board's words (integers) or real
values (a number with a point: word / 2^frac). ``set`` prints the board's reason when it
refuses (outside the range, not while armed); ``load FILE`` sets every parameter of a file
(``omburo design --params FILE`` writes one; ``list --write FILE`` too) and ``--save``
then writes the EEPROM.
Exit 0 when everything was done, 1 when the board refused or did not answer, 2 for bad
input.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from omburo.host.cli import UsageError, baud, emit, number, output_file

ACTIONS = ("list", "get", "set", "save", "reset", "load")


def _open(port: str, rate: int) -> Any:
    import serial  # pyserial

    link = serial.Serial()
    link.port, link.baudrate, link.timeout = port, rate, 0.02
    link.dtr = False  # opening does not reset an Arduino (its DTR line resets the Mega)
    try:
        link.open()
    except (serial.SerialException, OSError) as exc:
        raise UsageError(f"cannot open {port}: {exc}") from None
    return link


def _row(v: Any) -> dict[str, Any]:
    from omburo.host.firmware.params import SAFE_ARMED

    return {"index": v.index, "name": v.name, "value": v.value, "real": v.value / 2**v.frac,
            "default": v.default, "min": v.min, "max": v.max, "type": v.type, "frac": v.frac,
            "safe_armed": bool(v.flags & SAFE_ARMED)}  # fmt: skip


def _line(r: dict[str, Any]) -> str:
    star = "" if r["value"] == r["default"] else " *"
    armed = "armed-ok" if r["safe_armed"] else "disarmed"
    bounds = f"[{r['min']}, {r['max']}]"
    return (f"{r['name']:<13} {r['value']:>7}{star:<2} = {r['real']:<11.6g} "
            f"default {r['default']:>6}  {bounds} Q.{r['frac']} {armed}")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from omburo.host.firmware import params as prm

    if args.action in ("get", "set") and args.name is None:
        raise UsageError(f"param {args.action}: give the parameter's NAME")
    if args.action == "set" and args.value is None:
        raise UsageError("param set: give the VALUE (a word, or a real value with a point)")
    if args.action == "load" and args.name is None:
        raise UsageError("param load: give the FILE (omburo design --params writes one)")
    if args.action not in ("get", "set", "load") and args.name is not None:
        raise UsageError(f"param {args.action}: takes no NAME")
    if args.value is not None and args.action != "set":
        raise UsageError(f"param {args.action}: takes no VALUE")
    try:
        p = prm.by_name(args.name) if args.action in ("get", "set") else None
        word = p.word(args.value) if p is not None and args.action == "set" else None
        values = prm.read_param_file(args.name) if args.action == "load" else {}
    except (ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    link = _open(args.port, args.baud)
    client = prm.ParamClient(link, timeout_s=args.timeout)
    result: dict[str, Any] = {"port": args.port, "action": args.action}
    try:
        n, load = client.count()
        result["count"], result["eeprom"] = n, load
        if n != len(prm.PARAMS):
            raise prm.ParamError(f"the board has {n} parameters, this host {len(prm.PARAMS)}: "
                                 "firmware and host are of different builds")  # fmt: skip
        if args.action == "list":
            result["params"] = [_row(client.get(q.index)) for q in prm.PARAMS]
            if args.write is not None:
                text = prm.format_param_file({r["name"]: r["value"] for r in result["params"]},
                                             f"read from the board on {args.port}")  # fmt: skip
                args.write.write_text(text)
                result["written"] = str(args.write)
        elif args.action == "get":
            assert p is not None
            result["param"] = _row(client.get(p.index))
        elif args.action == "set":
            assert p is not None and word is not None
            result["param"] = _row(client.set(p.index, word))
        elif args.action == "save":
            result["bytes_programmed"] = client.save()
        elif args.action == "reset":
            client.reset()
        else:  # load
            result["set"] = [_row(client.set(prm.by_name(k).index, v)) for k, v in values.items()]
            if args.save:
                result["bytes_programmed"] = client.save()
    except prm.ParamError as exc:
        print(f"omburo param: {exc}", file=sys.stderr)
        if args.json:
            emit({**result, "error": str(exc)}, True, str)
        return 1
    finally:
        link.close()
    emit(result, args.json, _text)
    return 0


def _text(r: dict[str, Any]) -> str:
    head = f"{r['count']} parameters on {r['port']}; EEPROM at boot: {r['eeprom']}"
    if r["action"] == "list":
        return "\n".join([head, *(_line(x) for x in r["params"])])
    if r["action"] in ("get", "set"):
        return _line(r["param"])
    if r["action"] == "save":
        return f"saved: {r['bytes_programmed']} EEPROM bytes programmed"
    if r["action"] == "reset":
        return "every parameter at its compiled default (not saved: `omburo param save`)"
    lines = [_line(x) for x in r["set"]]
    if "bytes_programmed" in r:
        lines.append(f"saved: {r['bytes_programmed']} EEPROM bytes programmed")
    return "\n".join(lines)


def register(sub: argparse._SubParsersAction) -> None:
    from omburo.host.firmware.telemetry import TELEMETRY_BAUD

    p = sub.add_parser(
        "param", help="read and set the board's parameters (gains, limits)", description=__doc__
    )
    p.add_argument("action", choices=ACTIONS)
    p.add_argument("port", help="the board's telemetry port (/dev/ttyACM0, a pty)")
    p.add_argument("name", nargs="?", metavar="NAME|FILE",
                   help="get, set: the parameter (omburo param list); load: the file")  # fmt: skip
    p.add_argument("value", nargs="?", help="set: a word, or a real value (with a point)")
    p.add_argument("--save", action="store_true", help="load: then write the EEPROM")
    p.add_argument("--write", type=output_file, help="list: also write a parameter file")
    p.add_argument("--baud", type=baud, default=TELEMETRY_BAUD, help="default 115200")
    p.add_argument("--timeout", type=number(0.01, 60.0), default=0.5,
                   help="seconds to wait for each reply (default 0.5; 4 tries)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)

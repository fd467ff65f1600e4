"""atheris fuzz target for the Dynamixel 1.0 codec and stream decoder.

Run: ``python tests/fuzz/python/fuzz_dynamixel.py [libFuzzer flags] CORPUS_DIR...``
(e.g. ``-max_total_time=60 -artifact_prefix=build/fuzz/``); seed the corpus with
``seed_corpus.py``. Invariants checked on every input:

- ``decode_instruction`` / ``decode_status`` either succeed or raise ``DynamixelError``
  with a documented reason (anything else is a crash);
- a decoded packet re-encodes to exactly the input, and decoding that again gives the
  same packet (decode(build(decode(x))) == decode(x));
- the stream decoders never raise, in one chunk or cut at input-chosen points, give the
  same packets either way, and every packet they give is a substring of the input.
"""

from __future__ import annotations

import sys

import atheris

with atheris.instrument_imports():
    from omburo.protocol import dynamixel as dxl
    from omburo.protocol.errors import REASONS


def check(data: bytes) -> None:
    for decode in (dxl.decode_instruction, dxl.decode_status):
        try:
            p = decode(data)
        except dxl.DynamixelError as exc:
            if exc.reason not in REASONS or not str(exc):
                raise AssertionError(f"undocumented reason {exc.reason!r}") from exc
        else:
            wire = p.encode()
            if wire != data or decode(wire) != p:
                raise AssertionError(f"decode/build mismatch: {data.hex(' ')}")
            if isinstance(p, dxl.InstructionPacket) and dxl.encode(p.id, p.command) != data:
                raise AssertionError(f"typed command does not rebuild: {data.hex(' ')}")
    # chunk boundaries from the first byte, the rest is the stream
    step = (data[0] % 16) + 1 if data else 1
    body = data[1:]
    for direction in ("instruction", "status"):
        whole = dxl.StreamDecoder(direction)  # type: ignore[arg-type]
        a = [p.encode() for p in whole.feed(body) + whole.flush()]
        cut = dxl.StreamDecoder(direction)  # type: ignore[arg-type]
        b = []
        for i in range(0, len(body), step):
            b += [p.encode() for p in cut.feed(body[i : i + step])]
        b += [p.encode() for p in cut.flush()]
        if a != b:
            raise AssertionError(f"chunking changed the packets: {body.hex(' ')}")
        if any(p not in body for p in a):
            raise AssertionError("stream decoder invented a packet")


def main() -> None:
    atheris.Setup(sys.argv, check)
    atheris.Fuzz()


if __name__ == "__main__":
    main()

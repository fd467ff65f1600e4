"""atheris fuzz target for the MIP codec and stream decoder.

Run: ``python tests/fuzz/python/fuzz_mip.py [libFuzzer flags] CORPUS_DIR...``; seed the
corpus with ``seed_corpus.py``. Invariants checked on every input:

- ``decode_packet`` either succeeds or raises ``MipError`` with a documented reason;
- a decoded packet re-encodes to exactly the input and decodes again to the same packet
  and the same values; rebuilding each known field from its values decodes to the same
  values (decode(build(decode(x))) consistent);
- the input read as a payload behind a correct checksum obeys the same rules (random
  bytes alone rarely pass the checksum, so this reaches the field parsers);
- the stream decoder never raises, gives the same packets for any chunking, and every
  packet it gives is a substring of the input.
"""

from __future__ import annotations

import math
import sys

import atheris

with atheris.instrument_imports():
    from omburo.protocol import mip
    from omburo.protocol.errors import REASONS


def _same(a: object, b: object) -> bool:
    """Equality that treats NaN as equal to NaN (floats from arbitrary bytes can be NaN)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


def check_packet(data: bytes) -> None:
    try:
        p = mip.decode_packet(data)
    except mip.MipError as exc:
        if exc.reason not in REASONS or not str(exc):
            raise AssertionError(f"undocumented reason {exc.reason!r}") from exc
        return
    wire = p.encode()
    if wire != data or mip.decode_packet(wire) != p:
        raise AssertionError(f"decode/build mismatch: {data.hex(' ')}")
    values = p.values()
    for f in p.fields:
        v = mip.decode_field_data(p.descriptor_set, f.descriptor, f.data)
        if not v:
            continue
        rebuilt = mip.build_field_data(p.descriptor_set, f.descriptor, v)
        again = mip.decode_field_data(p.descriptor_set, f.descriptor, rebuilt)
        if not _same(again, v):
            raise AssertionError(f"field {f.descriptor:#x} does not survive a rebuild")
    if not isinstance(values, dict):
        raise AssertionError("values() is not a dict")


def check(data: bytes) -> None:
    check_packet(data)
    if data:
        head = bytes((0x75, 0x65, data[0], min(len(data) - 1, 255))) + data[1:256]
        check_packet(head + mip.fletcher(head))
    step = (data[0] % 16) + 1 if data else 1
    body = data[1:]
    whole = mip.StreamDecoder()
    a = [p.encode() for p in whole.feed(body) + whole.flush()]
    cut = mip.StreamDecoder()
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

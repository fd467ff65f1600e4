"""Write the golden vectors as seed files for the fuzzers: ``seed_corpus.py OUTDIR``.

Creates ``OUTDIR/dynamixel/<name>`` and ``OUTDIR/mip/<name>`` (raw bytes, one vector a
file, valid and invalid), plus one file per protocol with all valid vectors back to back
(a stream for the stream decoders). Prints the number of files written to stderr.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

VECTORS = Path(__file__).resolve().parents[2] / "vectors"


def write(outdir: Path) -> int:
    n = 0
    for proto in ("dynamixel", "mip"):
        doc = json.loads((VECTORS / f"{proto}.json").read_text())
        d = outdir / proto
        d.mkdir(parents=True, exist_ok=True)
        stream = b""
        for v in doc["vectors"]:
            b = bytes.fromhex(v["hex"])
            (d / v["name"]).write_bytes(b)
            n += 1
            if v["valid"]:
                stream += b
        # the fuzzers read byte 0 as the chunk step and the rest as a stream
        (d / "all_valid_stream").write_bytes(b"\x04" + stream)
        n += 1
    return n


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: seed_corpus.py OUTDIR", file=sys.stderr)
        return 2
    n = write(Path(argv[0]))
    print(f"wrote {n} seed files under {argv[0]}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

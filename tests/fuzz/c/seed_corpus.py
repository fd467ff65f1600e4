"""Seed corpora for the C fuzzers from the golden vectors: ``seed_corpus.py OUTDIR``.

Writes ``OUTDIR/dxl/`` (status and instruction vectors of tests/vectors/dynamixel.json) and
``OUTDIR/mip/`` (tests/vectors/mip.json): one raw file per vector, valid or not, plus
streams that exercise resynchronisation: all valid vectors back to back, the same with
noise between them, and each invalid vector followed by a valid one. Existing files of the
same name are overwritten; others are left alone (a corpus grows across runs).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

VECTORS = Path(__file__).resolve().parents[2] / "vectors"
TARGETS = {"dxl": "dynamixel.json", "mip": "mip.json"}


def seeds(vectors: list[dict]) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    valid = [bytes.fromhex(v["hex"]) for v in vectors if v["valid"]]
    for v in vectors:
        out[v["name"]] = bytes.fromhex(v["hex"])
    out["stream_all_valid"] = b"".join(valid)
    out["stream_with_noise"] = b"".join(bytes([i, 0xFF, 0x75]) + p for i, p in enumerate(valid))
    for v in vectors:
        if not v["valid"] and valid:
            out[f"resync_{v['name']}"] = bytes.fromhex(v["hex"]) + valid[0]
    return out


def write(outdir: Path) -> int:
    n = 0
    for target, name in TARGETS.items():
        vectors = json.loads((VECTORS / name).read_text())["vectors"]
        d = outdir / target
        d.mkdir(parents=True, exist_ok=True)
        for fname, data in seeds(vectors).items():
            (d / fname).write_bytes(data)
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

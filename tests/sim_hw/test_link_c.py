"""A serial link's queues and byte faults (sim_hw/csrc/link.c behind wire.Link) against
what sim_hw/devices/wire.py documents: 8N1 bytes of 10 bit times, output queued behind
output, a chunk stamped by its start or its end and never before the last byte received,
the line's bounded capacity, take_output by arrival, bursts, and seeded per-byte faults
whose draws do not depend on how the bytes are sliced."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis_budget import examples

from omburo.sim_hw.devices.wire import ByteFaults, Link, byte_time


@settings(max_examples=examples(50), deadline=None)
@given(baud=st.sampled_from([9600.0, 115200.0, 1e6]), n=st.integers(1, 300),
       start=st.floats(0.0, 1.0))  # fmt: skip
def test_bytes_take_ten_bit_times_each_behind_the_previous(baud, n, start) -> None:
    link = Link("x", baud)
    bt = byte_time(baud)
    assert bt == 10 / baud
    end = link.send(bytes(n), start)
    _, times = link.take_output(math.inf)
    # the k-th byte ends (k + 1) byte times after the start (a running sum: within an ulp
    # of the start's size per byte)
    assert times == pytest.approx([start + (k + 1) * bt for k in range(n)], abs=1e-12 * n)
    assert end == link.tx_free == pytest.approx(times[-1], abs=1e-12 * n)
    # output handed over earlier queues behind: it starts when the line is free
    link.send(b"\x01", start)
    (_, (t,)) = link.take_output(math.inf)
    assert t == end + (0.0 + bt)


def test_a_chunk_by_its_end_and_never_before_the_last_byte() -> None:
    link = Link("x", 1e6)
    link.receive(b"abc", end=0.01)
    items = link.peek_input(10)
    assert [b for _, b in items] == list(b"abc") and items[-1][0] == pytest.approx(0.01)
    link.receive(b"d", start=0.0)  # asked to start before the last byte: after it
    assert link.peek_input(10)[-1][0] == pytest.approx(0.01 + 1e-5)
    assert link.last_input_time == link.peek_input(10)[-1][0]


def test_the_line_holds_its_capacity_and_loses_the_rest() -> None:
    """A host writing faster than the line carries: what waits beyond an idle line's end
    is at most rx_capacity bytes; the rest of the chunk is lost and counted."""
    link = Link("x", 1310720.0, rx_capacity=8)  # a byte time of 2^-17 s: exact sums
    link.receive(bytes(100), start=0.0)  # on an idle line: all in its own time
    assert link.rx_overruns == 0
    link.receive(bytes(100), start=0.0)  # behind the first: 8 wait, 92 are lost
    assert link.rx_overruns == 92 and len(link.peek_input(1000)) == 108
    assert link.bytes_in == 200


def test_take_output_and_bursts() -> None:
    link = Link("x", 1e6)
    link.send(b"ab", 0.0)
    link.send(b"c", 1e-3)  # a gap: a second burst
    assert link.burst_end() == pytest.approx(2e-5)
    assert link.take_output(1e-5) == (b"a", [pytest.approx(1e-5)])
    assert link.take_output(2e-5)[0] == b"b"  # arrived at 2e-5: taken at 2e-5
    assert link.take_output(1e-3)[0] == b"" and link.next_output_time() == pytest.approx(1.01e-3)


N = 20_000


@pytest.mark.parametrize("kind", ["corrupt", "drop", "insert", "delay"])
def test_each_fault_at_its_rate_and_counted(kind: str) -> None:
    """20,000 bytes at a rate of 0.1: the count is binomial, mean 2,000, sd 42; 1,790 ..
    2,210 is five sd either side. The bytes out show what the counts say."""
    link = Link("x", 1e6, tx_faults=ByteFaults(**{kind: 0.1}), rng=np.random.default_rng(1))
    data = bytes(range(256)) * (N // 256) + bytes(N % 256)
    link.send(data, 0.0)
    out, times = link.take_output(math.inf)
    count = link.tx_faults.counts[kind]
    assert 1790 <= count <= 2210 and sum(link.tx_faults.counts.values()) == count
    match kind:
        case "corrupt":  # one bit flipped in each
            flips = [bin(a ^ b).count("1") for a, b in zip(data, out, strict=True)]
            assert flips.count(1) == count and flips.count(0) == N - count
        case "drop":
            assert len(out) == N - count
        case "insert":
            assert len(out) == N + count
        case "delay":  # the gap before a delayed byte: delay_s on top of its byte time
            gaps = np.diff([0.0, *times])
            assert int(np.sum(gaps > 1e-3)) == count


def test_faults_are_seeded_and_do_not_depend_on_the_slicing() -> None:
    """The same seed gives the same damage whether the bytes go at once or one by one (each
    byte takes its own draws); another seed gives other damage."""
    faults = ByteFaults(corrupt=0.05, insert=0.05, delay=0.05, delay_s=1e-4)
    data = bytes(range(256)) * 8

    def send(seed: int, sliced: bool) -> tuple[bytes, list[float]]:
        link = Link("x", 1e6, tx_faults=faults, rng=np.random.default_rng(seed))
        for chunk in [data[i : i + 1] for i in range(len(data))] if sliced else [data]:
            link.send(chunk, 0.0)
        return link.take_output(math.inf)

    whole, sliced = send(3, False), send(3, True)
    assert whole[0] == sliced[0] and whole[1] == pytest.approx(sliced[1], abs=1e-12)
    assert send(4, False)[0] != whole[0]
    link = Link("x", 1e6, rx_faults=faults, rng=np.random.default_rng(3))
    for i in range(len(data)):
        link.receive(data[i : i + 1], start=0.0)
    # the host's bytes take the other direction's draws: not the output's damage
    assert bytes(b for _, b in link.peek_input(1 << 20)) != whole[0]

"""What the live view (``--foxglove``, host/live.py) costs the loop it watches.

Run as a script with the venv's python; prints one Markdown section. A 125 Hz loop in this
process (the firmware's control period, as ``run --clock realtime`` ticks) offers each
period a state and a telemetry frame's bytes, as that runner does, for ``SECONDS`` with no
view, then with a view and a Foxglove WebSocket client subscribed on the loopback (a
process of its own, as the Foxglove app is). Measured: what the offers cost the loop, how
late its periods start, the publisher process's CPU, what the client receives. Target: the
offers well under 1 % of the 8 ms period (80 us).
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import subprocess
import sys
import time

from omburo.host.firmware.telemetry import COUNTER_NAMES, TelemetryFrame, encode_frame
from omburo.host.live import PUBLISH_HZ, LiveView

PERIOD_S = 0.008  # the firmware's control period (125 Hz)
SECONDS = 4.0


def _frame(seq: int) -> bytes:
    return encode_frame(TelemetryFrame(
        seq=seq, t_us=8000 * seq, theta=(819, -410), dtheta=(100, -50), enc_pos=(2048, 2100),
        enc_speed=(5, 0x405), goal_torque=(120, 0x400 | 80), u=(512, -256), flags=0x0F,
        state=1, imu_step=6, dxl_step=21, core_mode=1, core_fault=0, app_fault=0,
        fault_id=0, fault_info=0, servo_error=(0, 0), counters=dict.fromkeys(COUNTER_NAMES, 0),
    ))  # fmt: skip


def _loop(view: LiveView | None) -> tuple[list[float], list[float]]:
    """Run the 125 Hz loop for SECONDS: (lateness of each period s, offer cost s)."""
    frames = [_frame(k) for k in range(256)]
    late: list[float] = []
    cost: list[float] = []
    start = time.perf_counter()
    k = 0
    while (now := time.perf_counter()) - start < SECONDS:
        due = start + k * PERIOD_S
        if now < due:
            time.sleep(min(due - now, 0.002))
            continue
        late.append(now - due)
        state = [0.01 * (k % 50), -0.01, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
        if view is not None:
            t0 = time.perf_counter()
            view.offer_state(k * PERIOD_S, state, (0.001 * k, 0.0))
            view.offer_telemetry(frames[k % 256])
            cost.append(time.perf_counter() - t0)
        k += 1
    return late, cost


def _client(url: str, seconds: float) -> None:
    """Subscribe to every channel, count the messages for ``seconds`` once subscribed, print
    the count (the client process: ``bench_live_view.py --client URL SECONDS``)."""
    import websockets

    async def run() -> int:
        n = 0
        end = None
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"],
                                      compression=None) as ws:  # fmt: skip
            while end is None or time.monotonic() < end:
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(raw, str):
                    msg = json.loads(raw)
                    if msg["op"] == "advertise":
                        subs = [{"id": i, "channelId": c["id"]}
                                for i, c in enumerate(msg["channels"])]  # fmt: skip
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        print("subscribed", flush=True)
                        end = time.monotonic() + seconds
                else:
                    n += 1
        return n

    print(asyncio.run(run()), flush=True)


def _cpu_s(pid: int) -> float:
    """CPU time (user + system, s) process ``pid`` has used (/proc/PID/stat)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _p99(xs: list[float]) -> float:
    return sorted(xs)[int(0.99 * (len(xs) - 1))]


def main() -> None:
    # the loop as the real-time runners run theirs, SCHED_FIFO where permitted
    # (sim_hw/runtime/scheduling.py); the processes it starts from here on run normally
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(50))
        how = "SCHED_FIFO 50"
    except OSError:
        how = "normal scheduling (SCHED_FIFO not permitted)"
    bare_late, _ = _loop(None)
    view = LiveView(0)
    client = subprocess.Popen(
        [sys.executable, __file__, "--client", view.url, str(SECONDS)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert client.stdout is not None
    assert client.stdout.readline().strip() == "subscribed"
    cpu0 = _cpu_s(view.pid)
    late, cost = _loop(view)
    cpu = _cpu_s(view.pid) - cpu0
    received = int(client.stdout.readline())
    client.wait(timeout=10)
    view.close()
    print("### Live view (host/live.py, `--foxglove`)")
    print()
    print(f"A 125 Hz loop offering a state and a telemetry frame each period, {SECONDS:g} s "
          f"without and with a view and a subscribed client; publications at {PUBLISH_HZ:g} "
          f"Hz; the loop under {how}.")  # fmt: skip
    print()
    print("| metric | value | unit | target | note |")
    print("|---|---:|---|---:|---|")
    us = 1e6
    print(f"| live view: offers per period, median | {statistics.median(cost) * us:.1f} | us "
          "| <= 80 | offer_state + offer_telemetry, in the loop |")  # fmt: skip
    print(f"| live view: offers per period, max | {max(cost) * us:.0f} | us | | |")
    print(f"| live view: publisher process CPU | {cpu / SECONDS * 100:.1f} | % of a core | "
          "| its own process: never the loop's interpreter lock |")  # fmt: skip
    print(f"| live view: records dropped (pipe full) | {view.dropped} | records | 0 | |")
    print(f"| live view: period start lateness p99, no view | {_p99(bare_late) * 1e3:.2f} | ms "
          "| | the same loop alone |")  # fmt: skip
    print(f"| live view: period start lateness p99, view + client | {_p99(late) * 1e3:.2f} "
          "| ms | | |")  # fmt: skip
    print(
        f"| live view: messages the client received | {received / SECONDS:.0f} | per s | "
        f"| 3 data channels + /tf at {PUBLISH_HZ:g} Hz, the scene once a second |"
    )


if __name__ == "__main__":
    if sys.argv[1:2] == ["--client"]:
        _client(sys.argv[2], float(sys.argv[3]))
    else:
        main()

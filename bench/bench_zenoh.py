"""Zenoh benchmarks: latency of commands, throughput and cost of telemetry.

1. put → ports: a setpoint put by another process until the daemon ports have decoded,
   validated and handed it over (``LoopbackPorts``, the real validator), against the raw one-way
   Zenoh latency (a bare subscriber callback) measured the same way, in the same run.
2. put → pulse written: the real daemon on the sim at 1 kHz; a setpoint's ``stamp_ns`` against
   the daemon's own row stamp of the first tick that used it (tick start, when the loop takes
   the hand-off), plus that tick's compute time (the pulse write ends the tick's compute).
3. telemetry at the full tick rate (1 kHz): the daemon with and without the bus (baseline in the
   same process): messages per second a subscriber process receives, the bus thread's cost per
   message and per tick budget, and the loop's compute/lateness with and without it.

``--cpu N`` reserves CPU N for the loop in section 2, as ``stewart-rt run --cpu N`` does; the
publisher process then starts off that CPU too, as a sender on another host is. ``--spin`` (with
``--cpu``) keeps the loop awake between ticks, as ``run --spin`` and the shipped unit do.

Run: ``python bench/bench_zenoh.py [--quick] [--cpu N [--spin]]``. Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _stats import row, summary, time_calls

PUBLISHER = r"""
import json, sys, time, zenoh
from stewart_rt.edges.zenoh_config import open_client_session, wait_for_match
from stewart_rt.msgs.messages import Setpoint, encode
endpoint, key, rate, count, amp = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
s = open_client_session(connect=[endpoint])
pub = s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                          priority=zenoh.Priority.REAL_TIME, express=True)
assert wait_for_match(pub, 10.0)
sent = []
t0 = time.monotonic()
for i in range(count):
    delay = t0 + i / rate - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    stamp = time.time_ns()
    pub.put(encode(Setpoint(seq=i + 1, stamp_ns=stamp, pose=[amp * (i % 2), 0, 0, 0, 0, 0], source="bench")))
    sent.append((i + 1, stamp))
time.sleep(0.2)
pub.undeclare(); s.close()
print(json.dumps(sent))
"""

COUNTER = r"""
import sys, time, zenoh
from stewart_rt.edges.zenoh_config import open_client_session
endpoint, key, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
s = open_client_session(connect=[endpoint])
n = [0, 0.0]
def on(sample):
    if n[0] == 0:
        n[1] = time.monotonic()
    n[0] += 1
sub = s.declare_subscriber(key, on)
print("ready", flush=True)
deadline = time.monotonic() + seconds + 30
while n[0] == 0 and time.monotonic() < deadline:
    time.sleep(0.01)
start_count, start = n[0], time.monotonic()
time.sleep(seconds)
count, elapsed = n[0] - start_count, time.monotonic() - start
sub.undeclare(); s.close()
print(f"{count} {elapsed}")
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_publisher(endpoint: str, key: str, rate: float, count: int, amp: float = 0.002) -> dict[int, int]:
    out = subprocess.run(
        [sys.executable, "-c", PUBLISHER, endpoint, key, str(rate), str(count), str(amp)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


# ---------------------------------------------------------------------------- 1. put → ports


def bench_put_to_ports(count: int) -> dict[str, np.ndarray]:
    import zenoh
    from test_bus_ports import LoopbackPorts, setpoint

    from stewart_rt.config.loader import BusConfig
    from stewart_rt.edges.zenoh_bus import ZenohBus
    from stewart_rt.edges.zenoh_config import build_config
    from stewart_rt.msgs.messages import Setpoint, decode

    # raw one-way Zenoh: a bare peer whose callback only stamps the arrival
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    raw = zenoh.open(build_config(listen=[endpoint], connect=[]))
    arrivals: list[tuple[int, int]] = []
    sub = raw.declare_subscriber(
        "bench/raw/cmd/setpoint", lambda s: arrivals.append((time.time_ns(), bytes(s.payload)))
    )
    sent = run_publisher(endpoint, "bench/raw/cmd/setpoint", 200.0, count)
    sub.undeclare()
    raw.close()
    raw_us = np.array([(t - sent[decode(Setpoint, p).seq]) / 1e3 for t, p in arrivals])

    class StampingPorts(LoopbackPorts):
        """Ports that only decode and stamp: what the bus itself adds to raw Zenoh."""

        def on_setpoint_payload(self, payload: bytes) -> None:
            sp = decode(Setpoint, payload)
            self.accepted.append((sp.seq, sp.stamp_ns, time.time_ns()))

    results, thinned = {}, ""
    for label, kind, rate in (
        ("bus → ports that only decode", StampingPorts, 200.0),
        ("bus → ports accepted it", LoopbackPorts, 200.0),
        ("  the same, a 1 kHz stream", LoopbackPorts, 1000.0),
    ):
        ports = kind("bench")
        ports.on_setpoint_payload(setpoint([0.001, 0, 0, 0, 0, 0], seq=1))  # as the daemon's warm-up
        ports.accepted.clear()
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        with ZenohBus(ports, BusConfig(name="bench", listen=endpoint)) as bus:
            run_publisher(endpoint, bus.keys.setpoint, rate, count)
        results[label] = np.array([(handed - stamp) / 1e3 for _, stamp, handed in ports.accepted])
        c = bus.counters
        if rate > 200.0:
            thinned = (
                f"   the 1 kHz stream: {c.setpoints_received} received, {c.inputs_superseded} skipped for a newer one,"
                f" {len(ports.accepted)} checked and accepted, the intake rested {c.intake_rests} times"
            )
    print(f"\n1. setpoint put (another process, 200 Hz unless said, {count} puts) → delivered")
    print(f"   received {len(raw_us)}/{count} raw; " + ", ".join(f"{len(v)}/{count}" for v in results.values()))
    base = summary(raw_us)
    print("   " + row("raw Zenoh one-way (baseline)", base))
    for label, values in results.items():
        s = summary(values)
        print("   " + row(label, s) + f"  ({s['median_us'] - base['median_us']:+.0f} µs)")
    print(thinned)
    seqs = iter(range(10**6, 10**7))

    def check() -> None:
        ports.on_setpoint_payload(setpoint([0.002, 0, 0, 0, 0, 0], seq=next(seqs)))

    print("   " + row("of which ports decode+validate (in process)", summary(time_calls(check, 300, 20))))
    print("   " + row("  the same, each after a 5 ms sleep", summary(time_calls(check, 300, 20, gap_s=0.005))))
    return {"raw": raw_us, **results}


# ---------------------------------------------------------------------------- 2/3. the daemon


def make_daemon(rate_hz: float, endpoint: str | None, loop_cpu: int | None = None, awake: bool = False):
    from stewart_rt.config.loader import load_config, with_overrides
    from stewart_rt.service.daemon import Daemon

    bus = {"enabled": endpoint is not None, "name": "bench"}
    if endpoint:
        bus["listen"] = endpoint
    loop = {"rate_hz": rate_hz, "cpu": loop_cpu, "wait": "spin" if awake else "sleep"}
    cfg = with_overrides(load_config(None), loop=loop, bus=bus)
    return Daemon(cfg)


def phase_floor(delivery_us: np.ndarray, period_us: float, n: int = 200_000) -> np.ndarray:
    """A delivery latency plus the wait for the next tick (uniform over one period, as setpoints
    are not synchronised with the loop): what no intake design can beat on a fixed-rate loop."""
    rng = np.random.default_rng(0)
    return rng.choice(delivery_us, n) + rng.uniform(0.0, period_us, n)


def bench_put_to_pulse(
    count: int,
    rate_hz: float,
    deliveries: dict[str, np.ndarray] | None = None,
    loop_cpu: int | None = None,
    awake: bool = False,
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    daemon = make_daemon(rate_hz, endpoint, loop_cpu, awake)
    reader = daemon.ring.reader()
    first_tick: dict[int, tuple[int, float]] = {}
    done = threading.Event()

    def collect() -> None:  # first row of each setpoint seq: (tick start stamp, compute µs)
        from stewart_rt.msgs.rows import ROW_INT_INDEX, ROW_SLICES

        seq_col, stamp_col = ROW_INT_INDEX["setpoint_seq"], ROW_INT_INDEX["stamp_ns"]
        compute_col = ROW_SLICES["compute_us"].start
        while not done.is_set():
            b = reader.read_from_non_rt()
            if len(b):
                seqs = b.ints[:, seq_col]
                for i in np.flatnonzero(np.r_[True, seqs[1:] != seqs[:-1]]):
                    first_tick.setdefault(int(seqs[i]), (int(b.ints[i, stamp_col]), float(b.floats[i, compute_col])))
            time.sleep(0.01)

    collector = threading.Thread(target=collect, daemon=True)
    collector.start()
    daemon.start_threads(bus=True)

    def run_loop() -> None:
        if loop_cpu is not None:  # as `run --cpu` does, once the helpers have started
            from stewart_rt.rt.loop import reserve_cpu_for_loop

            # This moves the bench's other threads too, so the publisher process started next runs
            # off the loop's CPU, as a sender on another host does.
            print(f"   {reserve_cpu_for_loop(loop_cpu)}")
        daemon.run()

    runner = threading.Thread(target=run_loop, daemon=True)
    runner.start()
    from stewart_rt.service.state import DaemonState

    deadline = time.monotonic() + 120.0  # warm-up compiles after a kernel edit (the cache guard)
    active = {DaemonState.RUNNING, DaemonState.HOLDING, DaemonState.HOMING}
    while daemon.state not in active and time.monotonic() < deadline:
        time.sleep(0.05)
    try:
        sent = run_publisher(endpoint, "stewart/bench/cmd/setpoint", 50.0, count, amp=0.003)
        time.sleep(0.2)
    finally:
        daemon.request_stop()
        runner.join(timeout=30)
        daemon.stop_threads()
        done.set()
        collector.join()
    take_us = np.array([(first_tick[q][0] - t) / 1e3 for q, t in sent.items() if q in first_tick])
    pulse_us = np.array([(first_tick[q][0] - t) / 1e3 + first_tick[q][1] for q, t in sent.items() if q in first_tick])
    waits = "awake between ticks" if awake else "asleep between ticks"
    print(f"\n2. setpoint put → pulse written, daemon on the sim at {rate_hz:g} Hz ({daemon.realtime}; {waits})")
    print(
        f"   {len(take_us)}/{count} setpoints seen in the rows; accepted {daemon.counters.setpoints_accepted}, "
        f"rows the collector lost {reader.dropped_total}"
    )
    print("   " + row("put → tick takes it (row stamp)", summary(take_us)))
    print("   " + row("put → pulse written (+ tick compute)", summary(pulse_us)))
    if deliveries:
        period_us = 1e6 / rate_hz
        print(f"   floors (section 1's deliveries + the wait for the next tick, uniform over {period_us:.0f} µs):")
        for label, key in (("raw Zenoh + tick phase", "raw"), ("bus → ports + tick phase", "bus → ports accepted it")):
            if key in deliveries and len(deliveries[key]):
                floor = summary(phase_floor(deliveries[key], period_us))
                print("   " + row(label, floor))
        taken = summary(take_us)
        floor = summary(phase_floor(deliveries.get("raw", np.zeros(1)), period_us))
        print(
            f"   put → tick takes it over the raw floor: median {taken['median_us'] - floor['median_us']:+.0f} µs,"
            f" p99 {taken['p99_us'] - floor['p99_us']:+.0f} µs"
        )


def bench_telemetry(seconds: float, rate_hz: float) -> None:
    results = {}
    for with_bus in (False, True):
        endpoint = f"tcp/127.0.0.1:{free_port()}" if with_bus else None
        daemon = make_daemon(rate_hz, endpoint)
        counter = None
        if with_bus:
            daemon.start_threads(bus=True)
            counter = subprocess.Popen(
                [sys.executable, "-c", COUNTER, endpoint, "stewart/bench/state/telemetry", str(seconds)],
                stdout=subprocess.PIPE,
                text=True,
            )
            counter.stdout.readline()  # "ready"
        cpu0 = time.thread_time_ns()
        summary_ = daemon.run(duration_s=seconds + (3.0 if with_bus else 0.0))
        bus = next((t for t in daemon._threads if type(t).__name__ == "ZenohBus"), None)
        counters = bus.counters if bus else None
        daemon.stop_threads()
        received = None
        if counter:
            out, _ = counter.communicate(timeout=60)
            n, elapsed = out.split()
            received = int(n) / float(elapsed)
        results[with_bus] = (summary_, counters, received, time.thread_time_ns() - cpu0)
    base, _, _, _ = results[False]
    s, c, received, _ = results[True]
    budget_us = 1e6 / rate_hz
    per_msg_us = c.publish_cpu_ns / max(1, c.telemetry_published) / 1e3
    print(f"\n3. telemetry at the full tick rate ({rate_hz:g} Hz, every tick), daemon on the sim ({s.realtime})")
    print(f"   delivered to a subscriber process: {received:.0f} messages/s (ticks at {rate_hz:g}/s)")
    print(
        f"   published {c.telemetry_published}, ring drops {c.telemetry_dropped}; "
        f"bus thread CPU {per_msg_us:.1f} µs per message = {100 * per_msg_us / budget_us:.1f} % "
        f"of the {budget_us:.0f} µs tick"
    )
    for label, r in (("without bus (baseline)", base), ("with bus", s)):
        print(
            f"   loop {label:<24} compute p50 {r.compute_p50_us:7.1f} µs  p99 {r.compute_p99_us:7.1f} µs  "
            f"lateness p99 {r.lateness_p99_us:7.1f} µs  max {r.lateness_max_us:7.1f} µs  "
            f"missed {r.missed_deadlines}/{r.ticks}"
        )
    overhead = s.compute_p50_us - base.compute_p50_us
    print(
        f"   loop compute overhead (p50): {overhead:+.1f} µs = {100 * overhead / budget_us:+.2f} % of the tick budget"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    ap.add_argument("--rate", type=float, default=1000.0, help="daemon loop rate (default 1000 Hz)")
    ap.add_argument("--cpu", type=int, metavar="N", help="section 2: reserve CPU N for the loop, as `run --cpu N`")
    ap.add_argument("--spin", action="store_true", help="section 2: the loop stays awake between ticks (needs --cpu)")
    args = ap.parse_args()
    if args.spin and args.cpu is None:
        ap.error("--spin needs --cpu N: a loop that never sleeps needs a CPU of its own")
    n = 200 if args.quick else 1000
    deliveries = bench_put_to_ports(n)
    cpus = os.sched_getaffinity(0)
    bench_put_to_pulse(100 if args.quick else 300, args.rate, deliveries, loop_cpu=args.cpu, awake=args.spin)
    os.sched_setaffinity(0, cpus)  # the reservation moved this thread too (and the publisher it started)
    bench_telemetry(3.0 if args.quick else 10.0, args.rate)


if __name__ == "__main__":
    main()

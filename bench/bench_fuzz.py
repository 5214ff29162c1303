"""Flood a real daemon with hostile input over Zenoh on 127.0.0.1 (issue 16).

Two runs of ``stewart-rt run`` on the simulated plant at 500 Hz with an MCAP log, the same way:

1. quiet: no input for ``--quiet-s`` seconds (the baseline);
2. flood: ``--messages`` hostile payloads as fast as the daemon takes them (BLOCK puts): malformed
   and truncated JSON, deep nesting, payloads over the size limit (4 KiB .. 10 MiB), integers the
   rows cannot hold, unstamped / stale / far-future stamps, non-finite and out-of-envelope poses,
   unknown fields and schema versions, unique 64-character sources, forged sequence numbers, valid
   setpoints at random targets (to drive the motion shaping hard), hostile tracker poses, malformed
   and stale e-stop messages, and an engage→release pair every ``--estop-every`` messages.

Reported: messages sent, accepted and rejected (the daemon's counters and the bus's), whether the
daemon stayed alive and exited 0, missed deadlines and max compute / lateness against the quiet
run (per 10^4 ticks), missed deadlines in the flood daemon's own windows (``--rounds`` floods, each
followed by a quiet window as long, pooled: the ratio in one process), RSS growth from flood start
to end, pulses outside their limits, and per-tick velocity / acceleration over the limits in the
flood's MCAP log (the supervisor's own rule: ``v_k = Δp/dt_k``, ``a_k = 2 Δv / (dt_k + dt_{k−1})``
on the rows' ``period_us``; the ticks around an e-stop engage are left out, since a hold e-stop
stops the reference at once by design).

With ``--canary``, a process wakes every millisecond on the loop's CPU at SCHED_FIFO 90, above the loop, and
records when it woke over 1 ms late: nothing in the guest below it can delay it, so those are the
machine's stalls (the hypervisor taking the vCPU). The windows' misses that fall inside one are
reported apart, and the ratio is given with and without them. The canary's own wake-ups run on the
loop's CPU too, so it is off by default.

``--cpu N`` pins the daemon's loop as the shipped unit does (the daemon then keeps CPU N for the
loop alone); ``--sender-cpu M`` keeps this process, the sender, on CPU M, as an attacker on another
host is (its packets' work lands on the CPU that takes the NIC's interrupts, not the loop's).

Run: ``python bench/bench_fuzz.py [--messages N] [--quick] [--cpu N] [--sender-cpu M] [--canary]``. Figures are
printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "stewart_rt.cli"]
NAME = "fuzz"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


RX_LIMIT: int | None = None  # --rx-limit: Zenoh's own transport limit on received messages
LOOP_CPU: int | None = None  # --cpu: pin the daemon's loop thread, as the shipped unit does
PRELOAD: str | None = None  # --preload: a shared library (an allocator) LD_PRELOADed into the daemon
SENDER_CPU: int | None = None  # --sender-cpu: this process (the attacker) on one CPU, the daemon on all
SPIN = False  # --spin: the daemon's loop stays awake between ticks ([loop] wait = "spin")
ALL_CPUS = frozenset(os.sched_getaffinity(0))


def _on_all_cpus() -> None:  # in the daemon's child before exec: it must not inherit the sender's CPU
    os.sched_setaffinity(0, ALL_CPUS)


# A process that does nothing but wake every millisecond on one CPU, at FIFO 90 (above the loop's
# 80), and records when it woke more than STALL_S late. Nothing in the guest below FIFO 90 can
# delay it, so its stalls are the machine's (the hypervisor taking the vCPU): a miss of the loop
# inside one of them is not the flood's doing.
CANARY = r"""
import json, os, signal, sys, time
cpu, period_s, stall_s, out = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
os.sched_setaffinity(0, {cpu})
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(90))
    policy = "SCHED_FIFO 90"
except OSError:
    policy = "SCHED_OTHER"
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
period, stall = int(period_s * 1e9), int(stall_s * 1e9)
offset = time.time_ns() - time.monotonic_ns()
stalls = []
due = time.monotonic_ns()
while not stop:
    due += period
    ahead = due - time.monotonic_ns()
    if ahead > 0:
        time.sleep(ahead / 1e9)
    woke = time.monotonic_ns()
    if woke - due > stall:
        stalls.append((offset + due, offset + woke))
        due = woke
with open(out, "w") as f:
    json.dump({"policy": policy, "stalls": stalls}, f)
"""
CANARY_PERIOD_S = 0.001
CANARY_STALL_S = 0.001  # half a 500 Hz tick: long enough to make the loop late


def start_canary(cpu: int, out: Path) -> subprocess.Popen:
    args = [sys.executable, "-c", CANARY, str(cpu), str(CANARY_PERIOD_S), str(CANARY_STALL_S), str(out)]
    return subprocess.Popen(args, preexec_fn=_on_all_cpus if SENDER_CPU is not None else None)


def stop_canary(proc: subprocess.Popen, out: Path) -> dict:
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=10)
    return json.loads(out.read_text())


def start_daemon(endpoint: str, log: Path, duration_s: float | None = None) -> subprocess.Popen:
    args = [*CLI, "run", "--name", NAME, "--listen", endpoint, "--log", str(log), "--json"]
    if LOOP_CPU is not None:
        args += ["--cpu", str(LOOP_CPU)] + (["--spin"] if SPIN else [])
    if RX_LIMIT is not None:
        conf = log.with_suffix(".json5")
        conf.write_text(
            json.dumps(
                {
                    "mode": "peer",
                    "listen": {"endpoints": [endpoint]},
                    "scouting": {"multicast": {"enabled": False}},
                    "transport": {"link": {"rx": {"max_message_size": RX_LIMIT}}},
                }
            )
        )
        args += ["--zenoh-config", str(conf)]
    if duration_s is not None:
        args += ["--duration", str(duration_s)]
    env = None
    if PRELOAD is not None:  # another allocator for the daemon alone (the sender keeps its own)
        env = {**os.environ, "LD_PRELOAD": PRELOAD}
    return subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=_on_all_cpus if SENDER_CPU is not None else None,
    )


def wait_alive(session, timeout_s: float = 120.0) -> None:
    from stewart_rt.edges.zenoh_bus import Keys

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        replies = [r for r in session.get(Keys(NAME).query_status, timeout=1.0) if r.ok]
        if replies:
            from stewart_rt.msgs.messages import Status, decode

            st = decode(Status, bytes(replies[0].ok.payload))
            if st.counters.ticks > 200:
                return
        time.sleep(0.2)
    raise RuntimeError("the daemon never came up")


def query_status(session):
    from stewart_rt.edges.zenoh_bus import Keys
    from stewart_rt.msgs.messages import Status, decode

    for r in session.get(Keys(NAME).query_status, timeout=5.0):
        if r.ok:
            return decode(Status, bytes(r.ok.payload))
    return None


# ------------------------------------------------------------------------------------- payloads


def hostile_pool(rng: random.Random) -> list[tuple[str, bytes]]:
    """Fixed hostile payloads (key, bytes): everything the daemon must refuse."""
    now = time.time_ns()
    pose0 = [0.0] * 6
    sp = lambda **f: json.dumps({"seq": 1, "stamp_ns": now, "pose": pose0} | f).encode()  # noqa: E731
    pool: list[tuple[str, bytes]] = []
    for _ in range(40):
        n = rng.randrange(1, 300)
        pool.append(("setpoint", bytes(rng.randrange(256) for _ in range(n))))
    pool += [("setpoint", sp(seq=2**63)[: rng.randrange(5, 40)]) for _ in range(20)]  # truncated
    for depth in (500, 1000, 2000, 4000):
        pool.append(("setpoint", b'{"seq":1,"stamp_ns":1,"pose":' + b"[" * depth + b"]" * depth + b"}"))
        pool.append(
            ("setpoint", b'{"seq":1,"stamp_ns":1,"pose":[0,0,0,0,0,0],"x":' + b"[" * depth + b"]" * depth + b"}")
        )
    pool += [("setpoint", sp(seq=s)) for s in (2**63, 2**63 - 1, 2**64, 2**53, -1, 10**30)]
    pool += [("setpoint", sp(seq=1.5)), ("setpoint", sp(stamp_ns=0)), ("setpoint", sp(stamp_ns=2**63 - 1))]
    pool += [("setpoint", sp(stamp_ns=1)), ("setpoint", sp(stamp_ns=2**63)), ("setpoint", sp(schema_version=99))]
    pool += [("setpoint", sp(pose=[1e300, 0, 0, 0, 0, 0])), ("setpoint", sp(pose=[0.5, 0, 0, 0, 0, 0]))]
    pool += [("setpoint", sp(pose=[0, 0, 0])), ("setpoint", sp(pose="x")), ("setpoint", sp(unknown=1))]
    pool += [("setpoint", sp(velocity=[1e300] * 6)), ("setpoint", sp(source="s" * 65))]
    pool.append(("setpoint", b'{"seq":1,"stamp_ns":1,"pose":[1e999,0,0,0,0,0]}'))
    pool.append(("setpoint", b"[" * 4096))
    pool += [("setpoint", b"x" * (MAX + 1)), ("setpoint", b"{" * (64 << 10))]  # over the size limit
    # tracker poses and e-stop keys
    pool += [("pose", json.dumps({"stamp_ns": 2**63 - 1, "pose": pose0}).encode())]
    pool += [("pose", json.dumps({"stamp_ns": now, "pose": [1e300] * 6}).encode()), ("pose", b"{oops")]
    pool += [("release", json.dumps({"stamp_ns": 86_400 * 10**9, "engage": False}).encode())]
    pool += [("release", json.dumps({"stamp_ns": 0, "engage": False}).encode()), ("estop", b"{nope")]
    pool += [("estop", json.dumps({"stamp_ns": now, "engage": False}).encode())]  # a release on the wrong key
    return pool


MAX = 4096  # messages.MAX_INPUT_PAYLOAD_BYTES (imported below, after sys.path is set)
HUGE_EVERY = 50_000  # one 1 MiB and one 10 MiB payload this often


def flood(session, n: int, estop_every: int, seed: int = 1, on_progress=None) -> dict[str, int]:
    import msgspec
    import zenoh

    from stewart_rt.edges.zenoh_bus import Keys
    from stewart_rt.msgs.messages import MAX_SEQ, EStop, PoseMeasured, Setpoint

    rng = random.Random(seed)
    keys = Keys(NAME)
    pubs = {
        kind: session.declare_publisher(
            getattr(keys, {"pose": "pose_measured"}.get(kind, kind)), congestion_control=zenoh.CongestionControl.BLOCK
        )
        for kind in ("setpoint", "estop", "release", "pose")
    }
    for pub in pubs.values():
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
    enc = msgspec.json.Encoder().encode
    pool = hostile_pool(rng)
    lo = np.array([-0.03, -0.03, -0.025, -0.35, -0.35, -0.5]) * 0.8
    hi = -lo
    sent = dict.fromkeys(("setpoint", "estop", "release", "pose", "valid", "huge", "engages"), 0)
    seq = 1
    # The operator's stream has an unguessable source (as `stewart-rt publish` does); the forger
    # tries the names it can guess.
    valid_source = f"bench@{os.urandom(4).hex()}"
    marks = {n // 10, n // 2}
    for i in range(n):
        if on_progress is not None and i in marks:
            on_progress(i)
        r = rng.random()
        if estop_every and i % estop_every == estop_every - 1:
            pubs["estop"].put(enc(EStop(stamp_ns=time.time_ns(), engage=True, source="bench", reason="fuzz")))
            pubs["release"].put(enc(EStop(stamp_ns=time.time_ns(), engage=False, source="bench")))
            sent["estop"] += 1
            sent["release"] += 1
            sent["engages"] += 1
            continue
        if i % HUGE_EVERY == HUGE_EVERY - 1:
            pubs["setpoint"].put(b"[" * ((1 << 20) if (i // HUGE_EVERY) % 2 else (10 << 20)))
            sent["setpoint"] += 1
            sent["huge"] += 1
            continue
        if r < 0.10:  # a valid setpoint to a random target: the motion shaping's workout
            seq += 1
            pose = [float(lo[j] + rng.random() * (hi[j] - lo[j])) for j in range(6)]
            payload = enc(Setpoint(seq=seq, stamp_ns=time.time_ns(), pose=pose, source=valid_source))
            key = "setpoint"
            sent["valid"] += 1
        elif r < 0.13:  # a unique source (memory) with a valid pose
            payload = enc(
                Setpoint(seq=1, stamp_ns=time.time_ns(), pose=[0.0] * 6, source=f"{i:064d}"),
            )
            key = "setpoint"
        elif r < 0.135:  # forge the valid stream's sequence
            guess = rng.choice(["bench", "publish@localhost", f"publish@{socket.gethostname()}", ""])
            payload = enc(Setpoint(seq=MAX_SEQ, stamp_ns=time.time_ns(), pose=[0.0] * 6, source=guess))
            key = "setpoint"
        elif r < 0.20:  # tracker poses that jump about
            pose = [rng.uniform(-0.05, 0.05)] + [0.0] * 5
            payload = enc(PoseMeasured(stamp_ns=time.time_ns() + rng.choice([0, 10**9, -(10**9)]), pose=pose))
            key = "pose"
        else:
            key, payload = pool[rng.randrange(len(pool))]
        pubs[key].put(payload)
        sent[key] += 1
    for pub in pubs.values():
        pub.undeclare()
    sent["total"] = n
    return sent


def stall_probes(session, per_kind: int = 100, spacing_s: float = 0.01) -> list[tuple[str, int, int]]:
    """One input kind at a time, at 1/spacing_s per second, after an idle window of the same length:
    the windows (kind, wall ns from, to) in which the log's ticks show what each kind costs the loop."""
    import zenoh

    from stewart_rt.edges.zenoh_bus import Keys
    from stewart_rt.msgs.messages import Setpoint, encode

    keys = Keys(NAME)
    pub = session.declare_publisher(keys.setpoint, congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    far = [[0.024, 0.024, 0.02, 0.28, 0.28, 0.4], [-0.024, -0.024, -0.02, -0.28, -0.28, -0.4]]
    seq = [10**12]

    def valid_far(k: int) -> bytes:
        seq[0] += 1
        return encode(Setpoint(seq=seq[0], stamp_ns=time.time_ns(), pose=far[k % 2], source="probe"))

    kinds = {
        "idle": None,
        "10 MiB payload": lambda k: b"[" * (10 << 20),
        "1 MiB payload": lambda k: b"[" * (1 << 20),
        "4 KiB at the limit": lambda k: b'{"seq":1,"pose":"' + b"x" * 4000 + b'"}',
        "deep nesting (2000)": lambda k: (
            b'{"seq":1,"stamp_ns":1,"pose":[0,0,0,0,0,0],"x":' + b"[" * 2000 + b"]" * 2000 + b"}"
        ),
        "malformed": lambda k: b"{oops",
        "valid, far target (replan)": valid_far,
    }
    windows = []
    for kind, make in kinds.items():
        n = 20 if kind.startswith("10 MiB") else per_kind
        t0 = time.time_ns()
        for k in range(n):
            if make is not None:
                pub.put(make(k))
            time.sleep(spacing_s)
        time.sleep(0.1)  # the last one's effect
        windows.append((kind, t0, time.time_ns()))
    pub.undeclare()
    return windows


def rate_ratio(flood: float, quiet: float) -> float:
    """flood / quiet: inf over a quiet rate of 0, nan for 0 over 0."""
    return flood / quiet if quiet else float("inf") if flood else float("nan")


def window_stats(
    path: Path, windows: list[tuple[str, int, int]], machine_stalls: list[tuple[int, int]] = ()
) -> dict[str, dict]:
    """Per label, pooled over its windows (label, wall ns from, to): the loop's ticks there, their
    compute and lateness, and the deadlines missed inside them, from the rows' running count (a
    miss is charged to the window of the next row), also window by window as (ticks, missed).
    ``machine_stalls`` (wall ns from, to; the canary's) split the misses: those between two rows
    whose interval overlaps a stall are the machine's (``missed_in_machine_stalls``)."""
    from stewart_rt.analysis.replay import rows_from_log
    from stewart_rt.edges.mcap_reader import find_segments, read_log
    from stewart_rt.msgs.rows import ROW_INT_INDEX, ROW_SLICES

    ints, floats = rows_from_log(read_log(find_segments(path), warn=False))
    stamp, missed = ints[:, ROW_INT_INDEX["stamp_ns"]], ints[:, ROW_INT_INDEX["missed_deadlines"]]
    comp = floats[:, ROW_SLICES["compute_us"]][:, 0]
    late = floats[:, ROW_SLICES["lateness_us"]][:, 0]
    selections: dict[str, list[np.ndarray]] = {}
    for label, t0, t1 in windows:
        idx = np.flatnonzero((stamp >= t0) & (stamp <= t1))
        if len(idx) >= 2:
            selections.setdefault(label, []).append(idx)
    stalled = np.zeros(len(stamp), dtype=bool)  # row j: the interval (stamp[j-1], stamp[j]] met a stall
    for a, b in machine_stalls:
        stalled[1:] |= (stamp[1:] >= a) & (stamp[:-1] <= b)
    step = np.r_[0, np.diff(missed)]
    out = {}
    for label, parts in selections.items():
        sel = np.concatenate(parts)
        per_window = [[len(idx) - 1, int(missed[idx[-1]] - missed[idx[0]])] for idx in parts]
        by_machine = [int(step[idx[1:]][stalled[idx[1:]]].sum()) for idx in parts]
        out[label] = {
            "ticks": sum(t for t, _ in per_window),
            "missed_deadlines": sum(m for _, m in per_window),
            "missed_in_machine_stalls": sum(by_machine),
            "per_window": per_window,
            "per_window_in_machine_stalls": by_machine,
            "compute_p50_us": float(np.median(comp[sel])),
            "compute_p99_us": float(np.percentile(comp[sel], 99)),
            "compute_max_us": float(comp[sel].max()),
            "lateness_p99_us": float(np.percentile(late[sel], 99)),
            "lateness_max_us": float(late[sel].max()),
        }
    return out


# ------------------------------------------------------------------------------------- the log


def check_log(path: Path, safety) -> dict[str, float]:
    from stewart_rt.analysis.replay import rows_from_log
    from stewart_rt.config.loader import load_preset
    from stewart_rt.edges.mcap_reader import find_segments, read_log
    from stewart_rt.msgs.rows import ROW_INT_INDEX, ROW_SLICES, STATES

    contents = read_log(find_segments(path), warn=False)
    ints, floats = rows_from_log(contents)
    events = [m.data for m in contents.topic("/events")]
    stats = [m.data for m in contents.topic("/log_stats")]
    platform = load_preset("rotary")
    pmin = np.array([c.pulse_min_us for c in platform.calibration])
    pmax = np.array([c.pulse_max_us for c in platform.calibration])
    pw = floats[:, ROW_SLICES["pulse_widths_us"]]
    measured = ~np.isnan(pw).any(axis=1)
    outside = int(np.sum(((pw < pmin) | (pw > pmax)) & measured[:, None]))
    p = floats[:, ROW_SLICES["desired_pose"]]
    dt = floats[:, ROW_SLICES["period_us"]][:, 0] * 1e-6
    tick = ints[:, ROW_INT_INDEX["tick"]]
    state = np.array([STATES[int(s)] for s in ints[:, ROW_INT_INDEX["state_code"]]])
    vmax = np.array([safety.max_linear_speed_m_s] * 3 + [safety.max_angular_speed_rad_s] * 3)
    amax = np.array([safety.max_linear_accel_m_s2] * 3 + [safety.max_angular_accel_rad_s2] * 3)
    v = np.diff(p, axis=0) / dt[1:, None]  # v[k-1] is the step into row k
    a = 2 * np.diff(v, axis=0) / (dt[2:] + dt[1:-1])[:, None]  # a[k-2] at row k
    contiguous = np.diff(tick) == 1
    estop = state == "estop"
    # leave out the steps touching an e-stop (hold stops the reference at once) and log gaps
    near_estop = estop.copy()
    for shift in (1, 2):
        near_estop[shift:] |= estop[:-shift]
        near_estop[:-shift] |= estop[shift:]
    ok_v = contiguous & ~near_estop[1:]
    ok_a = ok_v[1:] & ok_v[:-1]
    over_v = np.abs(v[ok_v]) / vmax > 1 + 1e-9
    over_a = np.abs(a[ok_a]) / amax > 1 + 1e-9
    return {
        "rows": len(ints),
        "tick_gaps": int(np.sum(~contiguous)),
        "estop_rows": int(np.sum(estop)),
        "pulses_outside_limits": outside,
        "pulse_min_us": float(np.nanmin(pw)) if measured.any() else float("nan"),
        "pulse_max_us": float(np.nanmax(pw)) if measured.any() else float("nan"),
        "speed_over_limit_ticks": int(np.sum(over_v.any(axis=1))),
        "accel_over_limit_ticks": int(np.sum(over_a.any(axis=1))),
        "max_speed_ratio": float(np.max(np.abs(v[ok_v]) / vmax)) if ok_v.any() else 0.0,
        "max_accel_ratio": float(np.max(np.abs(a[ok_a]) / amax)) if ok_a.any() else 0.0,
        "max_lateness_us": float(np.max(floats[:, ROW_SLICES["lateness_us"]])),
        "max_compute_us": float(np.max(floats[:, ROW_SLICES["compute_us"]])),
        "p99_lateness_us": float(np.percentile(floats[:, ROW_SLICES["lateness_us"]], 99)),
        "desired_travel_m": float(np.sum(np.abs(np.diff(p[:, 0])))),
        "events_logged": len(events),
        "estop_events_logged": sum(1 for e in events if e.get("kind") == "estop"),
        "rejection_events_logged": sum(1 for e in events if e.get("kind") == "rejection"),
        "events_dropped": int(stats[-1].get("events_dropped", -1)) if stats else -1,
        "rows_dropped": int(stats[-1].get("rows_dropped", -1)) if stats else -1,
    }


def stop(proc: subprocess.Popen) -> dict:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    if proc.returncode != 0:
        print(err, file=sys.stderr)
    return {"returncode": proc.returncode, **(json.loads(out) if out.strip() else {})}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=1_000_000)
    ap.add_argument("--quiet-s", type=float, default=20.0)
    ap.add_argument("--estop-every", type=int, default=20_000)
    ap.add_argument(
        "--rounds", type=int, default=3, help="flood windows in the flood daemon, each followed by a quiet one as long"
    )
    ap.add_argument("--quick", action="store_true", help="20 000 messages, 5 s quiet run")
    ap.add_argument("--out", help="write the figures as JSON here too")
    ap.add_argument(
        "--rx-limit",
        type=int,
        metavar="BYTES",
        help="give the daemon a Zenoh config with transport.link.rx.max_message_size = BYTES",
    )
    ap.add_argument("--cpu", type=int, metavar="N", help="pin the daemon's loop to CPU N (the unit's --cpu 1)")
    ap.add_argument("--spin", action="store_true", help="with --cpu: the daemon's loop stays awake between ticks")
    ap.add_argument("--preload", metavar="LIB", help="LD_PRELOAD this library into the daemon (e.g. jemalloc)")
    ap.add_argument(
        "--sender-cpu",
        type=int,
        metavar="N",
        help="keep this process, the sender, on CPU N (an attacker on another host: its packets' work "
        "lands where the NIC's interrupts do, not on the loop's CPU)",
    )
    ap.add_argument(
        "--canary",
        action="store_true",
        help="run the machine-stall canary on the loop's CPU (it wakes there every ms, above the loop)",
    )
    args = ap.parse_args()
    if args.quick:
        args.messages, args.quiet_s, args.estop_every = 20_000, 5.0, 2_000

    global RX_LIMIT, LOOP_CPU, PRELOAD, SENDER_CPU, SPIN
    RX_LIMIT, LOOP_CPU, PRELOAD, SENDER_CPU = args.rx_limit, args.cpu, args.preload, args.sender_cpu
    SPIN = args.spin
    if SPIN and LOOP_CPU is None:
        ap.error("--spin needs --cpu")
    if SENDER_CPU is not None:  # before any thread starts: they inherit it
        os.sched_setaffinity(0, {SENDER_CPU})
    sys.path.insert(0, str(ROOT))
    from stewart_rt.config.loader import load_config
    from stewart_rt.edges.zenoh_config import open_client_session
    from stewart_rt.msgs.messages import MAX_INPUT_PAYLOAD_BYTES

    assert MAX_INPUT_PAYLOAD_BYTES == MAX
    safety = load_config(None).safety  # the daemon runs on the defaults too
    work = Path(tempfile.mkdtemp(prefix="stewart-fuzz-"))

    # The canary runs through both daemons, on the loop's CPU (CPU 0 when the loop is not pinned).
    canary_out = work / "canary.json"
    canary = start_canary(LOOP_CPU if LOOP_CPU is not None else 0, canary_out) if args.canary else None

    # 1. the quiet run
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_daemon(endpoint, work / "quiet.mcap")
    session = open_client_session(connect=[endpoint])
    wait_alive(session)
    time.sleep(args.quiet_s)
    quiet_status = query_status(session)
    session.close()
    quiet = stop(proc)
    quiet_log = check_log(work / "quiet.mcap", safety)

    # 2. the flood
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_daemon(endpoint, work / "flood.mcap")
    session = open_client_session(connect=[endpoint])
    wait_alive(session)
    time.sleep(2.0)  # settled
    rss_before_probes = rss_kib(proc.pid)
    windows = stall_probes(session, per_kind=30 if args.quick else 100)
    rss0 = rss_kib(proc.pid)
    rss_marks: dict[int, int] = {}
    t0 = time.monotonic()
    flood_start_ns = time.time_ns()
    sent = flood(
        session, args.messages, args.estop_every, on_progress=lambda i: rss_marks.update({i: rss_kib(proc.pid)})
    )
    flood_s = time.monotonic() - t0
    # The same process, alternating: a quiet window as long as the flood, then another flood.
    # A ratio from one pair of runs rests on a handful of misses; these windows pool more ticks.
    windows_ab = [("flood", flood_start_ns, time.time_ns())]
    first_flood_s = flood_s
    for _ in range(args.rounds - 1):
        t_quiet = time.time_ns()
        time.sleep(first_flood_s)
        windows_ab.append(("quiet", t_quiet, time.time_ns()))
        t_flood = time.time_ns()
        t1 = time.monotonic()
        more = flood(session, args.messages, args.estop_every, seed=len(windows_ab))
        flood_s += time.monotonic() - t1
        windows_ab.append(("flood", t_flood, time.time_ns()))
        for key, value in more.items():
            sent[key] = sent.get(key, 0) + value
    t_quiet = time.time_ns()
    time.sleep(max(2.0, first_flood_s))  # lets the intake drain and the summaries go out
    windows_ab.append(("quiet", t_quiet + 500_000_000, time.time_ns()))  # from 0.5 s after the flood
    alive = proc.poll() is None
    rss1 = rss_kib(proc.pid) if alive else 0
    status = query_status(session)
    session.close()
    result = stop(proc)
    canary_seen = stop_canary(canary, canary_out) if canary is not None else {"policy": "off", "stalls": []}
    log = check_log(work / "flood.mcap", safety)
    by_label = window_stats(work / "flood.mcap", windows + windows_ab, canary_seen["stalls"])
    alternating = {k: by_label.pop(k) for k in ("quiet", "flood") if k in by_label}
    stalls = by_label

    c = status.counters if status else None
    per10k = lambda s: 1e4 * s.get("missed_deadlines", 0) / max(1, s.get("ticks", 1))  # noqa: E731
    figures = {
        "messages_sent": sent,
        "flood_s": flood_s,
        "messages_per_s": sent["total"] / flood_s,
        "daemon_alive_after_flood": alive,
        "daemon_exit_code": result.get("returncode"),
        "setpoints_accepted": c.setpoints_accepted if c else None,
        "setpoints_rejected": c.setpoints_rejected if c else None,
        "poses_rejected": c.poses_rejected if c else None,
        "estops_engaged": c.estops_engaged if c else None,
        "releases_refused": c.releases_refused if c else None,
        "rss_growth_mb": (rss1 - rss0) / 1024,
        "rss_mb_at": {str(k): v / 1024 for k, v in sorted(rss_marks.items())} | {"end": rss1 / 1024},
        "rss_growth_after_first_tenth_mb": (rss1 - rss_marks.get(args.messages // 10, rss0)) / 1024,
        "rss_start_mb": rss0 / 1024,
        "rss_growth_over_probes_mb": (rss0 - rss_before_probes) / 1024,
        "stall_probes": stalls,
        "quiet": {
            "ticks": quiet.get("ticks"),
            "missed_deadlines": quiet.get("missed_deadlines"),
            "missed_per_10k_ticks": per10k(quiet),
            "compute_max_us": quiet.get("compute_max_us"),
            "compute_p99_us": quiet.get("compute_p99_us"),
            "lateness_max_us": quiet.get("lateness_max_us"),
            "lateness_p99_us": quiet.get("lateness_p99_us"),
            "log": quiet_log,
            "status_ticks": quiet_status.counters.ticks if quiet_status else None,
        },
        "flood": {
            "ticks": result.get("ticks"),
            "missed_deadlines": result.get("missed_deadlines"),
            "missed_per_10k_ticks": per10k(result),
            "compute_max_us": result.get("compute_max_us"),
            "compute_p99_us": result.get("compute_p99_us"),
            "lateness_max_us": result.get("lateness_max_us"),
            "lateness_p99_us": result.get("lateness_p99_us"),
            "log_dropped": result.get("log_dropped"),
            "log": log,
        },
    }
    q, f = figures["quiet"], figures["flood"]
    figures["missed_deadline_ratio"] = rate_ratio(f["missed_per_10k_ticks"], q["missed_per_10k_ticks"])
    for window in alternating.values():
        window["missed_per_10k_ticks"] = per10k(window)
    figures["alternating"] = alternating
    aq, af = (alternating.get(k, {}).get("missed_per_10k_ticks", 0.0) for k in ("quiet", "flood"))
    figures["alternating_missed_deadline_ratio"] = rate_ratio(af, aq)
    # the same without the misses inside the canary's stalls: what the flood itself cost
    own = {
        k: 1e4 * (w["missed_deadlines"] - w["missed_in_machine_stalls"]) / max(1, w["ticks"])
        for k, w in alternating.items()
    }
    oq, of = own.get("quiet", 0.0), own.get("flood", 0.0)
    figures["canary"] = {
        "policy": canary_seen["policy"],
        "stalls": len(canary_seen["stalls"]),
        "longest_ms": max(((b - a) / 1e6 for a, b in canary_seen["stalls"]), default=0.0),
    }
    figures["alternating_outside_machine_stalls"] = {"quiet_per_10k": oq, "flood_per_10k": of}
    figures["alternating_outside_machine_stalls_ratio"] = rate_ratio(of, oq)
    print(json.dumps(figures, indent=2, default=float))
    print(
        f"\n{sent['total']:,} hostile messages in {flood_s:.1f} s ({figures['messages_per_s']:,.0f}/s); "
        f"daemon alive: {alive}, exit {result.get('returncode')}; accepted {figures['setpoints_accepted']}, "
        f"rejected {figures['setpoints_rejected']} setpoints, {figures['poses_rejected']} poses; "
        f"e-stops engaged {figures['estops_engaged']} ({sent['engages']} scheduled; the rest from the hostile pool"
        f" and the e-stop intake's fail-safe engage when a flood outruns it)\n"
        f"missed deadlines per 10^4 ticks: quiet {q['missed_per_10k_ticks']:.2f}, flood "
        f"{f['missed_per_10k_ticks']:.2f}; max compute quiet {q['compute_max_us']:.0f} µs, flood "
        f"{f['compute_max_us']:.0f} µs; max lateness quiet {q['lateness_max_us']:.0f} µs, flood "
        f"{f['lateness_max_us']:.0f} µs\n"
        f"RSS growth {figures['rss_growth_mb']:.1f} MB "
        f"({figures['rss_growth_after_first_tenth_mb']:.1f} MB after the first tenth); "
        f"pulses outside limits {log['pulses_outside_limits']}; "
        f"ticks over speed {log['speed_over_limit_ticks']}, over accel {log['accel_over_limit_ticks']} "
        f"(max ratios {log['max_speed_ratio']:.3f}, {log['max_accel_ratio']:.3f})"
    )
    aw = {k: alternating.get(k, {"ticks": 0, "missed_deadlines": 0}) for k in ("quiet", "flood")}
    canary_line = (
        f"\n  the canary ({figures['canary']['policy']} on the loop's CPU) saw "
        f"{figures['canary']['stalls']} machine stalls over {CANARY_STALL_S * 1e3:g} ms "
        f"(longest {figures['canary']['longest_ms']:.1f} ms); misses inside them, "
        f"per window: quiet {aw['quiet'].get('per_window_in_machine_stalls')}, "
        f"flood {aw['flood'].get('per_window_in_machine_stalls')}\n"
        f"  outside the machine's stalls: quiet {oq:.2f}, flood {of:.2f} per 10^4 ticks: "
        f"×{figures['alternating_outside_machine_stalls_ratio']:.2f}"
        if canary is not None
        else ""
    )
    print(
        f"one daemon, {args.rounds} flood windows of {args.messages:,} messages between quiet windows as long: "
        f"quiet {aw['quiet']['missed_deadlines']} missed in {aw['quiet']['ticks']} ticks ({aq:.2f} per 10^4), "
        f"flood {aw['flood']['missed_deadlines']} in {aw['flood']['ticks']} ({af:.2f} per 10^4): "
        f"×{figures['alternating_missed_deadline_ratio']:.2f}\n"
        f"  per window (ticks, missed): quiet {aw['quiet'].get('per_window')}, flood {aw['flood'].get('per_window')}"
        + canary_line
    )
    print("\nper input kind, one at a time at 100/s (the loop's ticks meanwhile):")
    for kind, st in stalls.items():
        print(
            f"  {kind:<28} compute p50 {st['compute_p50_us']:7.0f} p99 {st['compute_p99_us']:7.0f} "
            f"max {st['compute_max_us']:7.0f} µs; lateness p99 {st['lateness_p99_us']:7.0f} max "
            f"{st['lateness_max_us']:7.0f} µs ({st['ticks']} ticks)"
        )
    if args.out:
        Path(args.out).write_text(json.dumps(figures, indent=2, default=float))
    for p in work.glob("*"):
        p.unlink()
    os.rmdir(work)


if __name__ == "__main__":
    main()

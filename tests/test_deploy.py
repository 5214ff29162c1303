"""The shipped systemd unit: its sandbox reproduced in a mount namespace, a clean stop, and systemd's checks.

The sandbox test mirrors what ``ProtectSystem=strict``, ``ProtectHome=true``, ``PrivateTmp=true``
and the ``CacheDirectory=``/``LogsDirectory=``/``StateDirectory=`` lines do, with ``unshare``
(root only): the whole tree read-only (the package folder included), an empty read-only
``/root`` and ``/home`` with ``HOME`` pointing nowhere, private ``/tmp`` and ``/var/tmp``, and
writable ``/var/cache/stewart-rt``, ``/var/log/stewart-rt`` and ``/var/lib/stewart-rt``. In it the
unit's ``ExecStartPre`` (``warmup``) builds the compile cache and the daemon starts, runs and
writes a complete log.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from stewart_rt.edges.mcap_reader import read_log
from stewart_rt.service.notify import Heartbeat

REPO = Path(__file__).resolve().parents[1]
UNIT = REPO / "deploy" / "stewart-rt.service"
CLI = [sys.executable, "-m", "stewart_rt.cli"]


def unit_settings() -> dict[str, list[str]]:
    """``Key=value`` lines of the unit, every value of repeated keys."""
    out: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", "[")) or "=" not in line:
            continue
        key, _, value = line.partition("=")
        out.setdefault(key, []).append(value)
    return out


def test_the_unit_declares_the_sandbox_the_next_test_reproduces():
    u = unit_settings()
    assert u["ProtectSystem"] == ["strict"] and u["ProtectHome"] == ["true"] and u["PrivateTmp"] == ["true"]
    assert u["CacheDirectory"] == ["stewart-rt"]
    assert "NUMBA_CACHE_DIR=/var/cache/stewart-rt/numba" in u["Environment"]
    assert any("warmup" in v for v in u["ExecStartPre"])
    assert u["Type"] == ["notify"] and u["WatchdogSec"] and u["KillMode"] == ["mixed"]
    assert u["StartLimitBurst"] and u["StartLimitIntervalSec"]
    assert u["DevicePolicy"] == ["closed"] and u["DeviceAllow"] and u["CapabilityBoundingSet"] == [""]
    assert "MemoryDenyWriteExecute" not in u  # numba's JIT needs writable executable memory
    assert any("--cpu" in v and "--spin" in v for v in u["ExecStart"])


def _unit_cpu_flags() -> list[str]:
    """The unit's ``--cpu 1 --spin``, on this machine's last CPU (none on a single CPU)."""
    cpus = os.sched_getaffinity(0)
    return ["--cpu", str(max(cpus)), "--spin"] if len(cpus) > 1 else []


def _sandbox_script(base: Path, commands: list[list[str]]) -> str:
    """A shell script for ``unshare --mount`` that builds the unit's sandbox and runs ``commands``."""
    prefix = Path(sys.base_prefix)
    home_prefix = prefix if str(prefix).startswith("/root/") else None
    lines = ["set -e"]
    # The service's own folders, writable, at the paths the unit gives them.
    for top, sub in (("/var/cache", "cache"), ("/var/log", "logs"), ("/var/lib", "state")):
        lines += [
            f"mount -t tmpfs -o mode=0755 tmpfs {top}",
            f"mkdir -p {top}/stewart-rt",
            f"mount --bind {base / sub} {top}/stewart-rt",
        ]
    # ProtectHome=true: nothing of /root or /home. The interpreter of this test lives under /root
    # (pyenv); keep just that, read-only, as the unit's /opt venv would be.
    if home_prefix is not None:
        lines += [f"mount --bind {home_prefix} {base / 'stage'}"]
    lines += ["mount -t tmpfs -o mode=0755 tmpfs /root"]
    if home_prefix is not None:
        lines += [f"mkdir -p {home_prefix}", f"mount --bind {base / 'stage'} {home_prefix}"]
        lines += [f"mount -o remount,bind,ro {home_prefix}"]
    lines += ["mount -o remount,ro /root", "mount -t tmpfs -o ro tmpfs /home"]
    # PrivateTmp=true. A checkout under /tmp (as CI clones it) is kept, read-only, at its path: the
    # unit's package lives in /opt, which PrivateTmp does not touch.
    repo_in_tmp = str(REPO).startswith(("/tmp/", "/var/tmp/"))
    if repo_in_tmp:
        lines += [f"mount --bind {shlex.quote(str(REPO))} /mnt"]
    lines += ["mount -t tmpfs -o mode=1777 tmpfs /tmp", "mount -t tmpfs -o mode=1777 tmpfs /var/tmp"]
    if repo_in_tmp:
        lines += [f"mkdir -p {shlex.quote(str(REPO))}", f"mount --bind /mnt {shlex.quote(str(REPO))}"]
        lines += [f"mount -o remount,bind,ro {shlex.quote(str(REPO))}"]
    # ProtectSystem=strict: everything else read-only, the package folder included.
    lines += ["mount -o remount,bind,ro /"]
    lines += ["cd /var/lib/stewart-rt"]
    for cmd in commands:
        lines.append(" ".join(shlex.quote(c) for c in cmd))
    return "\n".join(lines) + "\n"


def _sandbox_env() -> dict[str, str]:
    return {
        "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
        "HOME": "/nonexistent",
        "PYTHONPATH": str(REPO),
        "NUMBA_CACHE_DIR": "/var/cache/stewart-rt/numba",
        "CACHE_DIRECTORY": "/var/cache/stewart-rt",
        "RERUN_ANALYTICS": "0",
        "PYTHONDONTWRITEBYTECODE": "1",
    }


@pytest.mark.slow  # a cold compile inside the sandbox
@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("unshare") is None, reason="needs root and unshare")
def test_the_daemon_starts_and_runs_inside_the_units_sandbox():
    base = Path(tempfile.mkdtemp(prefix="stewart-rt-sandbox-", dir="/var/tmp"))
    try:
        for sub in ("cache", "logs", "state", "stage"):
            (base / sub).mkdir()
        probe = [sys.executable, "-c", f"open({str(REPO / 'probe')!r}, 'w')"]
        script = _sandbox_script(
            base,
            [
                # The sandbox is real: the package folder and the home cannot be written.
                ["sh", "-c", " ".join(shlex.quote(c) for c in probe) + " 2>/dev/null && exit 9 || true"],
                ["sh", "-c", "test ! -w /root && test ! -e /nonexistent"],
                [*CLI, "warmup", "--config", str(REPO / "deploy" / "sim.toml")],
                [
                    *CLI,
                    "run",
                    "--config",
                    str(REPO / "deploy" / "sim.toml"),
                    "--duration",
                    "2",
                    "--no-realtime",
                    "--no-bus",
                    "--log",
                    "/var/log/stewart-rt/run.mcap",
                    "--json",
                    *_unit_cpu_flags(),
                ],
            ],
        )
        r = subprocess.run(
            ["unshare", "--mount", "--propagation", "private", "sh", "-c", script],
            capture_output=True,
            text=True,
            timeout=1200,  # a cold compile inside: minutes on a loaded 2-core machine
            env=_sandbox_env(),
        )
        assert r.returncode == 0, r.stderr[-3000:]
        assert "no locator" not in r.stderr and "Traceback" not in r.stderr
        assert "kernels compiled and cached" in r.stderr and "ready: running" in r.stderr
        if len(os.sched_getaffinity(0)) > 1:  # the unit's --cpu: the loop's CPU reserved inside the sandbox too
            assert "other threads on CPU" in r.stderr and "awake between ticks" in r.stderr, r.stderr[-2000:]
        summary = json.loads(r.stdout.strip().splitlines()[-1])
        assert summary["state"] == "stopped" and summary["ticks"] > 500
        assert any((base / "cache" / "numba").rglob("*.nbi"))  # the cache went where the unit says
        log = read_log(base / "logs" / "run.mcap", warn=False)
        assert not log.truncated and log.final_stats()["final"] is True
        assert not (REPO / "probe").exists()
    finally:
        shutil.rmtree(base, ignore_errors=True)


def _wait_for_line(stream, needle: str, timeout_s: float = 120.0) -> list[str]:
    seen = []
    deadline = time.monotonic() + timeout_s
    for line in stream:
        seen.append(line)
        if needle in line or time.monotonic() > deadline:
            break
    return seen


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_the_whole_process_group_stops_cleanly_and_keeps_the_log(tmp_path, signum):
    """``systemctl stop`` without KillMode=mixed, or Ctrl-C in a terminal: every process gets the signal."""
    log_path = tmp_path / "run.mcap"
    p = subprocess.Popen(
        [*CLI, "run", "--no-bus", "--no-realtime", "--log", str(log_path), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as under systemd or a shell job
    )
    try:
        seen = _wait_for_line(p.stderr, "ready")
        assert any("ready" in line for line in seen), "".join(seen)
        time.sleep(1.0)
        os.killpg(p.pid, signum)
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 0, err
    assert json.loads(out)["state"] == "stopped"
    log = read_log(log_path, warn=False)
    assert not log.truncated, log.warnings
    assert log.final_stats()["final"] is True
    messages = [m.data["message"] for m in log.topic("/events")]
    assert any("stopped" in m for m in messages), messages


needs_systemd_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")


def _verify_problems(unit) -> list[str]:
    """What ``systemd-analyze verify`` says of a unit (and the drop-ins beside it), but the absent install."""
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    return [
        line
        for line in (r.stdout + r.stderr).splitlines()
        if line.strip() and "/opt/stewart-rt/venv/bin/stewart-rt is not executable" not in line
    ]


@needs_systemd_analyze
def test_systemd_analyze_verify_finds_nothing_but_the_absent_install(tmp_path):
    unit = tmp_path / "stewart-rt.service"
    shutil.copy(UNIT, unit)
    assert _verify_problems(unit) == []


@needs_systemd_analyze
def test_the_realtime_drop_in_verifies_and_grants_two_capabilities_only(tmp_path):
    shutil.copy(UNIT, tmp_path / "stewart-rt.service")
    drop_in = UNIT.parent / "stewart-rt-realtime.conf"
    (tmp_path / "stewart-rt.service.d").mkdir()
    shutil.copy(drop_in, tmp_path / "stewart-rt.service.d" / "realtime.conf")
    # systemd-analyze reads the drop-in beside the unit: an unknown key would show here
    assert _verify_problems(tmp_path / "stewart-rt.service") == []
    keys = [line.split("=", 1) for line in drop_in.read_text().splitlines() if "=" in line and not line.startswith("#")]
    assert dict(keys) == {
        "CapabilityBoundingSet": "CAP_SYS_NICE CAP_IPC_LOCK",
        "AmbientCapabilities": "CAP_SYS_NICE CAP_IPC_LOCK",
    }


def _recv_all(sock, until: str, timeout_s: float = 120.0) -> list[str]:
    got: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            got.append(sock.recv(4096).decode())
        except TimeoutError:
            continue
        if any(until in g for g in got):
            break
    return got


def test_the_daemon_tells_systemd_ready_feeds_the_watchdog_and_says_stopping(tmp_path):
    """Type=notify and WatchdogSec= through a real notify socket, as systemd would listen on it."""
    path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        sock.settimeout(0.5)
        env = {**os.environ, "NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000"}
        p = subprocess.Popen(
            [*CLI, "run", "--no-bus", "--no-realtime"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        try:
            got = _recv_all(sock, "READY=1")
            got += _recv_all(sock, "WATCHDOG=1", timeout_s=30)
            pings_before = sum("WATCHDOG=1" in g for g in got)
            got += _recv_all(sock, "never", timeout_s=1.0)  # a second of running: a few more feeds
            p.send_signal(signal.SIGTERM)
            got += _recv_all(sock, "STOPPING=1", timeout_s=60)
            p.communicate(timeout=60)
        finally:
            p.kill()
    assert p.returncode == 0
    assert any("STATUS=warming up" in g for g in got)
    ready = next(i for i, g in enumerate(got) if "READY=1" in g)
    assert all("WATCHDOG=1" not in g for g in got[:ready])  # no feed before the loop ticks
    assert sum("WATCHDOG=1" in g for g in got) > pings_before >= 1
    assert "STOPPING=1" in got[-1]


def test_the_heartbeat_stops_feeding_when_the_loop_stops_ticking(tmp_path):
    path = tmp_path / "notify.sock"
    ticks = {"n": 0}
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        sock.settimeout(0.2)
        env = {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "200000"}
        hb = Heartbeat(lambda: ticks["n"], lambda: "running", poll_s=0.01, environ=env).start()
        try:
            for _ in range(40):  # a loop that ticks for 0.4 s
                ticks["n"] += 1
                time.sleep(0.01)
            fed_while_ticking = sum("WATCHDOG=1" in g for g in _recv_all(sock, "never", timeout_s=0.3))
            # The loop hangs from here: the count no longer moves.
            fed_while_hung = sum("WATCHDOG=1" in g for g in _recv_all(sock, "never", timeout_s=0.6))
        finally:
            hb.stop()
    assert fed_while_ticking >= 2
    assert fed_while_hung <= 1  # at most the feed for the last tick seen before the hang


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_spin_keeps_the_reserved_cpu_awake_and_says_so():
    """``--cpu N --spin`` runs the daemon awake between ticks ([loop] wait = "spin"), parks and exits 0.
    How it waits is checked in tests/test_loop.py; here, that the CLI wires it and the ready line says it."""
    cpu = max(os.sched_getaffinity(0))
    done = subprocess.run(
        [*CLI, "run", "--no-realtime", "--no-bus", "--cpu", str(cpu), "--spin", "--duration", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    ready = [line for line in done.stderr.splitlines() if "ready:" in line]
    assert ready and ready[0].endswith("awake between ticks"), done.stderr
    assert json.loads(done.stdout)["ticks"] > 0


def test_cpu_reserves_its_cpu_for_the_loop_thread(tmp_path):
    """``--cpu N``: the loop thread runs on N alone, and nothing else of the daemon may run there:
    not Zenoh's threads, not the Python helpers, not the log worker's process."""
    cpu = max(os.sched_getaffinity(0))
    rest = ",".join(str(c) for c in sorted(os.sched_getaffinity(0) - {cpu}))
    p = subprocess.Popen(
        [
            *CLI,
            "run",
            "--no-realtime",
            "--cpu",
            str(cpu),
            "--listen",
            "tcp/127.0.0.1:0",
            "--log",
            str(tmp_path / "r.mcap"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        seen = _wait_for_line(p.stderr, "ready")
        assert any(f"loop pinned to CPU {cpu}, " in line and f"on CPU {rest}" in line for line in seen), "".join(seen)

        def allowed(pid: int, tid: int) -> set[int]:
            status = Path(f"/proc/{pid}/task/{tid}/status").read_text()
            cpus = next(line.split(":", 1)[1].strip() for line in status.splitlines() if "Cpus_allowed_list" in line)
            return {c for part in cpus.split(",") for c in _cpu_range(part)}

        assert allowed(p.pid, p.pid) == {cpu}  # the main thread runs the loop
        helpers = [int(t) for t in os.listdir(f"/proc/{p.pid}/task") if int(t) != p.pid]
        pgrep = subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True)
        workers = [int(pid) for pid in pgrep.stdout.split()]
        assert len(helpers) >= 4 and workers  # Zenoh's runtime and intakes, the recorder; its worker
        for tid in helpers:
            assert cpu not in allowed(p.pid, tid), tid
        for child in workers:
            for tid in os.listdir(f"/proc/{child}/task"):
                assert cpu not in allowed(child, int(tid)), (child, tid)
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 0


def _cpu_range(part: str) -> range:
    lo, _, hi = part.partition("-")
    return range(int(lo), int(hi or lo) + 1)

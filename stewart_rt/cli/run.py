"""`stewart-rt run`: the daemon (docs/interfaces.md). With no options: the simulated plant, holding home.

Start-up, in order, so that a bad input fails before anything moves and Ctrl-C works at any
moment: check the inputs (rate bound, trajectory, gains, log folder, display); build the daemon;
open the bus (status says ``warming up``); compile the kernels on a helper thread while the main
thread stays free for signals; start the loggers (their processes never act on SIGINT/SIGTERM, so a
Ctrl-C or ``systemctl stop`` to the whole process group never cuts the log: the daemon closes them);
pin the loop to ``[loop] cpu``; run. A ``ready`` line (and systemd's ``READY=1``) follows the
first tick; systemd's watchdog is fed while the loop ticks (:mod:`stewart_rt.service.notify`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

from stewart_rt.cli.common import CliError, print_json
from stewart_rt.config.loader import (
    BACKENDS,
    MAX_LOOP_RATE_HZ,
    PRESETS,
    ConfigError,
    load_config,
    platform_from_table,
    with_overrides,
)
from stewart_rt.core.controllers import CONTROLLERS
from stewart_rt.core.trajectories import TRAJECTORIES


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", metavar="FILE", help="daemon TOML (platform, backend, loop, controller, safety, bus, log)"
    )
    p.add_argument("--preset", choices=PRESETS, help="platform preset (default rotary)")
    p.add_argument("--backend", choices=BACKENDS, help="driver backend (default sim)")
    p.add_argument("--port", metavar="DEV", help="serial device for maestro/ssc32")
    p.add_argument("--baud", type=int, help="serial baud rate (default 115200)")
    p.add_argument("--rate", type=float, metavar="HZ", help=f"loop rate (default 500, at most {MAX_LOOP_RATE_HZ:g})")
    p.add_argument("--controller", choices=tuple(CONTROLLERS), help="default pb-sismc")
    p.add_argument("--gains", metavar="FILE|NAME", help="gains TOML or shipped set name")
    p.add_argument(
        "--trajectory",
        metavar="NAME",
        help="built-in trajectory (default hold): " + "; ".join(f"{k}: {v}" for k, v in TRAJECTORIES.items()),
    )
    p.add_argument("--duration", type=float, metavar="S", help="stop (and park) after S seconds")
    p.add_argument("--log", metavar="FILE.mcap", help="record telemetry to MCAP")
    p.add_argument("--rerun", metavar="off|spawn|connect[=ADDR]|FILE.rrd", help="live Rerun view (default off)")
    p.add_argument("--name", help="platform name: Zenoh keys live under stewart/<name>/ (default stewart)")
    p.add_argument("--cpu", type=int, metavar="N", help="pin the loop thread to CPU N ([loop] cpu; default unpinned)")
    p.add_argument(
        "--spin",
        action="store_true",
        help='keep the loop\'s CPU awake between ticks ([loop] wait = "spin"; needs --cpu)',
    )
    p.add_argument("--zenoh-config", metavar="FILE", help="full Zenoh JSON5 config (router, TLS, ACL)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="Zenoh endpoint to connect to")
    p.add_argument("--listen", metavar="ENDPOINT", help="Zenoh endpoint to listen on")
    p.add_argument("--no-bus", action="store_true", help="run without Zenoh")
    p.add_argument("--no-realtime", action="store_true", help="do not request SCHED_FIFO / mlockall")
    p.add_argument("--json", action="store_true", help="print the exit summary as JSON")


def build_config(args: argparse.Namespace):
    if args.rate is not None and not (math.isfinite(args.rate) and 0 < args.rate <= MAX_LOOP_RATE_HZ):
        raise CliError(
            f"--rate (loop.rate_hz): must be above 0 and at most {MAX_LOOP_RATE_HZ:g} Hz "
            f"(the tick and the simulated plant need up to ≈0.3 ms), got {args.rate:g}"
        )
    try:
        cfg = load_config(args.config)
        if args.preset:
            cfg = dataclasses.replace(cfg, platform=platform_from_table({"preset": args.preset}))
        return with_overrides(
            cfg,
            backend={"kind": args.backend, "port": args.port, "baud": args.baud},
            loop={
                "rate_hz": args.rate,
                "realtime": False if args.no_realtime else None,
                "cpu": args.cpu,
                "wait": "spin" if args.spin else None,
            },
            controller={"kind": args.controller, "gains": args.gains, "trajectory": args.trajectory},
            bus={
                "name": args.name,
                "zenoh_config": args.zenoh_config,
                "listen": args.listen,
                "connect": tuple(args.connect) if args.connect else None,
                "enabled": False if args.no_bus else None,
            },
            log={"mcap": args.log, "rerun": args.rerun},
        )
    except ConfigError as exc:
        raise CliError(str(exc)) from None


def check_inputs(cfg, args: argparse.Namespace) -> list[str]:
    """Everything that can be refused before the driver opens; returns warnings to print."""
    warnings: list[str] = []
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise CliError("--duration: must be a positive number of seconds")
    if cfg.controller.trajectory not in TRAJECTORIES:
        names = ", ".join(TRAJECTORIES)
        raise CliError(f"controller.trajectory: unknown name {cfg.controller.trajectory!r} (expected one of {names})")
    if cfg.loop.cpu is not None:
        allowed = sorted(os.sched_getaffinity(0))
        if cfg.loop.cpu not in allowed:
            cpus = ", ".join(map(str, allowed))
            raise CliError(f"loop.cpu: CPU {cfg.loop.cpu} is not available to this process (allowed: {cpus})")
    if cfg.log.mcap:
        folder = Path(cfg.log.mcap).expanduser().absolute().parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CliError(f"log.mcap: cannot create the folder {folder} ({exc.strerror or exc})") from None
        if not os.access(folder, os.W_OK | os.X_OK):
            raise CliError(f"log.mcap: the folder {folder} is not writable by this user")
    rerun = cfg.log.rerun
    if rerun == "spawn" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise CliError(
            "log.rerun spawn: no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY are unset); "
            "use --rerun FILE.rrd, or --rerun connect=ADDR to a viewer elsewhere"
        )
    if cfg.controller.gains is not None:
        warnings.extend(check_gains(cfg))
    return warnings


def check_gains(cfg) -> list[str]:
    """Refuse a gain set tuned for another platform or for a faster loop; warn for a slower one.

    Discrete-time gains tuned at rate R are designed for the step 1/R: a slower loop (bigger step)
    can push the super-twisting term past its stability bound, a faster one only makes it gentler.
    """
    from stewart_rt.config.gains_files import load_gains
    from stewart_rt.core.gains import GainsError

    rate = cfg.loop.rate_hz
    try:
        gains = load_gains(cfg.controller.gains, cfg.platform, rate, cfg.closed_loop_servo_frame_s)
    except GainsError as exc:
        raise CliError(str(exc)) from None
    if gains.preset and gains.preset != cfg.platform.name:
        raise CliError(
            f"controller.gains: {gains.name!r} was tuned for the {gains.preset!r} platform, "
            f"this one is {cfg.platform.name!r}; tune a set for it (stewart-rt tune) or use the shipped default"
        )
    if gains.min_rate_hz <= 0 and gains.rate_hz > 0:
        if rate < gains.rate_hz * 0.999:
            raise CliError(
                f"controller.gains: {gains.name!r} was tuned at {gains.rate_hz:g} Hz; refusing it at {rate:g} Hz "
                f"(a slower loop than the tuning rate can destabilise the discrete design)"
            )
        if rate > gains.rate_hz * 1.001:
            return [f"gains {gains.name!r} were tuned at {gains.rate_hz:g} Hz and run here at {rate:g} Hz"]
    return []


class _Terminated(Exception):
    """SIGTERM before the loop started."""


def _wait_interruptibly(work, what: str) -> None:
    """Run ``work`` on a helper thread; the main thread waits in short steps so a signal gets through.

    numba compiles in C (LLVM) for seconds at a time; on the main thread Python would run the
    SIGINT handler only after that. Nothing has moved yet, so SIGINT exits at once (130) and
    SIGTERM (``systemctl stop``) at once with 0, as a stop of a running daemon does.
    """
    done = threading.Event()
    failure: list[BaseException] = []

    def target() -> None:
        try:
            work()
        except BaseException as exc:  # re-raised on the main thread
            failure.append(exc)
        finally:
            done.set()

    def on_term(signum, frame):
        raise _Terminated

    old_term = signal.signal(signal.SIGTERM, on_term)
    threading.Thread(target=target, name=what, daemon=True).start()
    try:
        while not done.wait(0.05):
            pass
    except (KeyboardInterrupt, _Terminated) as exc:
        code = 0 if isinstance(exc, _Terminated) else 130
        print(f"stewart-rt run: stopped while {what}; nothing moved", file=sys.stderr, flush=True)
        # The helper thread is still inside numba: no interpreter shutdown, just leave.
        os._exit(code)
    finally:
        signal.signal(signal.SIGTERM, old_term)
    if failure:
        raise failure[0]


@contextlib.contextmanager
def _children_ignore_stop_signals():
    """Processes started inside never act on SIGINT/SIGTERM: they inherit them blocked.

    A thread's signal mask survives fork and exec, so the log and Rerun workers spawned here
    outlive a Ctrl-C or a ``systemctl stop`` sent to the whole process group, and finish when the
    daemon closes their pipe, writing the footer and the stop events. Only this thread blocks
    them, and only meanwhile: a signal to the daemon in that moment reaches its other threads,
    and Python runs the handler on the main thread right after, so none is lost.
    """
    stop_signals = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, stop_signals)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _endpoints_line(daemon) -> str:
    for t in getattr(daemon, "_threads", []):
        networking = getattr(t, "networking", "")
        if networking:
            return networking
    return ""


def run(args: argparse.Namespace) -> int:
    t_start = time.monotonic()
    # Ctrl-C works from the first moment, even when the shell started us with SIGINT ignored
    # (`stewart-rt run &` in a script): until the park handler takes over, it ends the start-up.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    cfg = build_config(args)
    for w in check_inputs(cfg, args):
        print(f"stewart-rt run: warning: {w}", file=sys.stderr)
    from drivers import DriverError
    from stewart_rt.cli.warmup import compile_kernels
    from stewart_rt.core.gains import GainsError
    from stewart_rt.rt.loop import reserve_cpu_for_loop
    from stewart_rt.service.daemon import Daemon, install_signal_handlers
    from stewart_rt.service.notify import Heartbeat, notify
    from stewart_rt.service.state import DaemonState, check_transition

    try:
        daemon = Daemon(cfg)
    except (GainsError, DriverError, ConfigError, ValueError) as exc:
        raise CliError(str(exc)) from None
    # The start-up line goes to stderr, so it never mixes with --json on stdout.
    print(
        f"stewart-rt: {cfg.platform.name} on {cfg.backend.kind}, {cfg.controller.kind} at {cfg.loop.rate_hz:g} Hz; "
        f"feedback: {daemon.feedback}"
        + (f"; Zenoh keys stewart/{cfg.bus.name}/..." if cfg.bus.enabled else "")
        + (f"; logging to {Path(cfg.log.mcap).absolute()}" if cfg.log.mcap else "")
        + ("" if args.duration else "; Ctrl-C parks at home and exits"),
        file=sys.stderr,
        flush=True,
    )
    heartbeat = None
    try:
        try:
            daemon.start_threads(bus=cfg.bus.enabled)
        except ValueError as exc:  # a bad Zenoh config or endpoint (ZenohConfigError): one line
            raise CliError(str(exc)) from None
        endpoints = _endpoints_line(daemon)
        if endpoints:
            print(f"stewart-rt: Zenoh {endpoints}", file=sys.stderr, flush=True)
        daemon.state = check_transition(daemon.state, DaemonState.WARMING_UP)
        notify("STATUS=warming up (compiling kernels)")
        if cfg.backend.kind == "sim":
            _wait_interruptibly(lambda: compile_kernels(cfg), "compiling kernels")
        else:
            _wait_interruptibly(daemon.warm_up, "compiling kernels")
        daemon.state = check_transition(daemon.state, DaemonState.STARTING)
        with _children_ignore_stop_signals():
            try:
                daemon.start_threads(log_path=cfg.log.mcap, rerun=cfg.log.rerun, bus=False)
            except (ValueError, OSError) as exc:
                raise CliError(f"log: {exc}") from None
        install_signal_handlers(daemon)
        pinned = ""

        def ready() -> None:
            print(
                f"stewart-rt: ready: {daemon.state.value} after {time.monotonic() - t_start:.1f} s"
                + (f", {pinned}" if pinned else ""),
                file=sys.stderr,
                flush=True,
            )

        heartbeat = Heartbeat(
            lambda: daemon.ticks,
            lambda: daemon.state.value,
            on_ready=ready,
        ).start()
        if cfg.loop.cpu is not None:
            # After every helper has started: a thread inherits the CPUs of the thread that starts it.
            pinned = reserve_cpu_for_loop(cfg.loop.cpu)
            if cfg.loop.wait == "spin":
                pinned += ", awake between ticks"
        daemon.run(duration_s=args.duration)
    except DriverError as exc:
        raise CliError(f"driver: {exc}") from None
    finally:
        if heartbeat is not None:
            heartbeat.stop()
        daemon.stop_threads()
    summary = daemon.summary()
    if args.json:
        print_json(dataclasses.asdict(summary))
    else:
        print(
            f"stewart-rt: {summary.ticks} ticks at {summary.rate_hz:g} Hz, "
            f"{summary.missed_deadlines} missed deadlines, "
            f"lateness p99 {summary.lateness_p99_us:.0f} µs, compute p99 {summary.compute_p99_us:.0f} µs "
            f"({summary.realtime}); setpoints {summary.setpoints_accepted} accepted, "
            f"{summary.setpoints_rejected} rejected",
            file=sys.stderr,
        )
    return 0

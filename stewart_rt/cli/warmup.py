"""`stewart-rt warmup`: compile every numba kernel the daemon runs into the cache, then exit.

The first `stewart-rt run` on a fresh install otherwise spends its start-up compiling (tens of
seconds on a loaded machine). The install step and the systemd unit's ``ExecStartPre=`` run this,
so the daemon itself starts from the cache. It runs the real daemon for a few ticks on the
simulated plant (no bus, no log, no real-time request), which compiles exactly what a tick uses,
the plant's kernels included; numba keys its cache on types, not values, so any platform, rate or
backend then starts warm.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

from stewart_rt.cli.common import CliError, print_json
from stewart_rt.config.loader import Config, ConfigError, load_config
from stewart_rt.rt.clock import WallClock


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="the daemon TOML the service will run (default: built-in)")
    p.add_argument("--json", action="store_true", help="print what was compiled and where, as JSON")


def cache_location() -> str:
    """Where numba keeps the compiled kernels."""
    folder = os.environ.get("NUMBA_CACHE_DIR")
    return folder if folder else "beside the sources (__pycache__)"


PLANT_COMPILE_TIMEOUT_S = 600.0


def compile_plant() -> None:
    """Compile the simulated plant's kernels into the cache (one step of the rotary plant).

    Any preset would do: the kernels take the platform as arrays, so one compile serves all.
    """
    from sim_plant.plant import Plant
    from stewart_rt.config.loader import load_preset

    Plant(load_preset("rotary"), engine="numba").step(1e-3)


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """The child gets SIGKILL when the thread that started it ends: a Ctrl-C that exits the parent
    at once (os._exit) must not leave a compile running on the other core."""
    import ctypes
    import signal

    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG


def plant_kernels_cached() -> bool:
    """Whether the plant's integrator is in numba's cache already (built from these sources)."""
    from sim_plant import kernel
    from stewart_rt.kernel_cache import index_files

    return bool(index_files(Path(kernel.__file__), "integrate"))


def start_plant_compile() -> subprocess.Popen[bytes] | None:
    """Compile the plant's kernels in a child process, on the other core, while this one compiles the
    controller's; None where no child can be started (the caller's own run then compiles them)
    or where they are cached already: a warm start loads them in milliseconds here, while a child
    costs a second of imports on a 2-core machine that is starting everything else."""
    if plant_kernels_cached():
        return None
    code = "from stewart_rt.cli.warmup import compile_plant; compile_plant()"
    try:
        return subprocess.Popen(
            [sys.executable, "-c", code],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
    except OSError:
        return None


def compile_kernels(cfg: Config, ticks: int = 20) -> float:
    """Run the daemon's tick ``ticks`` times on the simulated plant; returns the seconds it took.

    The plant's kernels (about half the cold compile) build in a child process meanwhile, so a
    cold start takes the longer of the two compiles rather than their sum. If the child fails,
    the run below compiles what it missed, so the result is the same, only slower.
    """
    from stewart_rt.config.loader import with_overrides
    from stewart_rt.service.daemon import Daemon

    t0 = time.monotonic()
    child = start_plant_compile()
    try:
        sim = with_overrides(
            dataclasses.replace(cfg, log=dataclasses.replace(cfg.log, mcap=None, rerun="off")),
            backend={"kind": "sim"},
            loop={"realtime": False},
            controller={"trajectory": "hold"},
            bus={"enabled": False},
        )
        daemon = Daemon(sim)
        daemon.warm_up()  # the controller's kernels, in this process
        # the awake wait's spin (`run --spin`), whatever this config's wait
        WallClock.for_loop(cfg.loop.rate_hz, cfg.loop.spin_margin_s, awake=True).warm_up()
        if child is not None:
            child.communicate(timeout=PLANT_COMPILE_TIMEOUT_S)
        daemon.run(max_ticks=ticks)
    finally:
        if child is not None and child.poll() is None:  # interrupted (Ctrl-C) or timed out
            child.kill()
            child.wait()
    return time.monotonic() - t0


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        raise CliError(str(exc)) from None
    seconds = compile_kernels(cfg)
    where = cache_location()
    if args.json:
        print_json({"seconds": seconds, "cache": where})
    else:
        print(f"stewart-rt warmup: kernels compiled and cached in {seconds:.1f} s ({where})", file=sys.stderr)
    return 0

"""`stewart-rt`: one entry point, one sub-command per module (docs/interfaces.md).

Each command lives in ``stewart_rt/cli/<module>.py`` with ``register(parser)`` and
``run(args) -> int``. Modules load lazily so `stewart-rt ik` never pays for Zenoh or Rerun.

Importing this package first gives numba a cache folder it can write (see
:func:`ensure_numba_cache_dir`), before any compiled module is imported.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path

DESCRIPTION = (
    "stewart-rt: a real-time servo controller service for 6-DOF rotary-servo Stewart platforms. "
    "`stewart-rt run` starts the daemon (simulated plant by default; a Maestro or SSC-32 board with "
    "--config), which takes pose setpoints over Zenoh and drives the servos at a fixed rate; the other "
    "commands move, watch, simulate, tune and replay it."
)


def _writable(folder: Path) -> bool:
    """Whether numba can keep its cache in ``folder`` (it must create files there)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def ensure_numba_cache_dir(environ: dict[str, str] | None = None) -> str | None:
    """Point ``NUMBA_CACHE_DIR`` at a writable folder when numba's own choices would fail.

    numba caches beside the sources (``__pycache__``) or in the user's cache folder; under a
    sandbox (a read-only install, no home: systemd's ``ProtectSystem=strict``/``ProtectHome=``)
    both fail and every ``cache=True`` kernel raises "no locator available" at import. Order:
    an explicit ``NUMBA_CACHE_DIR``; the sources' folder if writable; systemd's
    ``$CACHE_DIRECTORY``; ``$XDG_CACHE_HOME`` or ``~/.cache``; the temp folder. Returns the
    folder it set, or None when numba's default works.
    """
    env = os.environ if environ is None else environ
    if env.get("NUMBA_CACHE_DIR"):
        return None
    if _writable(Path(__file__).resolve().parents[1] / "core" / "__pycache__"):
        return None
    candidates = [Path(p) / "numba" for p in env.get("CACHE_DIRECTORY", "").split(":") if p]
    xdg = env.get("XDG_CACHE_HOME") or (str(Path(env["HOME"]) / ".cache") if env.get("HOME") else "")
    if xdg:
        candidates.append(Path(xdg) / "stewart-rt" / "numba")
    candidates.append(Path(tempfile.gettempdir()) / f"stewart-rt-numba-{os.getuid()}")
    for folder in candidates:
        if _writable(folder):
            env["NUMBA_CACHE_DIR"] = str(folder)
            return str(folder)
    return None


if ensure_numba_cache_dir():
    # the guard at ``import stewart_rt`` ran before this folder was chosen
    from stewart_rt.kernel_cache import drop_stale_kernel_caches

    drop_stale_kernel_caches()

#: command name → (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("run", "run the real-time daemon (default: simulated plant, hold home)"),
    "ik": ("ik", "inverse kinematics of one pose"),
    "workspace": ("workspace", "scan the reachable workspace; write PNG plots and a CSV"),
    "simulate": ("simulate", "closed-loop simulation of a thesis scenario with metrics"),
    "tune": ("tune", "PSO gain tuning over a scenario; writes a gains TOML"),
    "robustness": ("robustness", "gain, rate, delay, noise and plant-variant sweeps with gain margins"),
    "publish": ("publish", "publish a pose, a trajectory, e-stop or release over Zenoh"),
    "watch": ("watch", "live telemetry and status lines from Zenoh"),
    "status": ("status", "query a daemon's status"),
    "replay": ("replay", "summarise an MCAP log, or replay it to Rerun or Zenoh"),
    "emulate-board": ("emulate_board", "a servo-board emulator on a pseudo-terminal, backed by the plant"),
    "calibrate": ("calibrate", "jog one servo at a time to find its PW0 and direction"),
    "warmup": ("warmup", "compile the numba kernels into the cache ahead of the first run"),
}


def available_commands() -> dict[str, tuple[str, str]]:
    return {
        name: (mod, help_)
        for name, (mod, help_) in COMMANDS.items()
        if importlib.util.find_spec(f"stewart_rt.cli.{mod}") is not None
    }


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stewart-rt", description=DESCRIPTION)
    from stewart_rt import __version__

    parser.add_argument("--version", action="version", version=f"stewart-rt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    cmds = available_commands()
    wanted = next((a for a in sys.argv[1:] if not a.startswith("-")), None)
    for name, (mod, help_) in cmds.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_module=mod)
        if wanted is None or wanted == name or wanted not in cmds:
            # Only the chosen command's module is imported, to keep start-up fast.
            importlib.import_module(f"stewart_rt.cli.{mod}").register(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:
        # Ctrl-C while a command still loads (its imports take seconds on a busy machine): no traceback.
        return 130


def _main(argv: list[str] | None) -> int:
    # Lazy, for Ctrl-C: `from stewart_rt.cli import main` stays stdlib-only, so an interrupt during
    # the heavy imports lands in main's handler. It also comes after the numba cache folder is set.
    from stewart_rt.cli.common import CliError

    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    parser = build_parser()
    given = sys.argv[1:]
    if not given:
        # Bare `stewart-rt`: say what it is and how to start, rather than start moving a platform.
        parser.print_help()
        print("\nstart the daemon with `stewart-rt run`; every command has --help.")
        return 0
    args = parser.parse_args(given)
    if not getattr(args, "command", None):
        args = parser.parse_args(["run", *given])
    module = importlib.import_module(f"stewart_rt.cli.{args._module}")
    try:
        return int(module.run(args) or 0)
    except CliError as exc:
        print(f"stewart-rt {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        # `stewart-rt watch | head`: the reader left. Point stdout at /dev/null so the interpreter's
        # final flush does not raise again, and exit as a pipe writer does.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

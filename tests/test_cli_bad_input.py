"""Bad input is one line on stderr and a non-zero exit, before anything moves (issue 14, sections 8 and 9)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from test_zenoh_reachability import free_block

from stewart_rt.cli import main
from stewart_rt.config.loader import ConfigError, load_config
from stewart_rt.edges.mcap_reader import read_log
from stewart_rt.edges.zenoh_config import PORT_ENV

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "stewart_rt.cli"]


def one_line_error(capsys, argv: list[str], needle: str, code: int = 2) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err.strip()
    lines = [line for line in err.splitlines() if "error" in line]
    assert len(lines) == 1 and needle in lines[0], err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["run", "--trajectory", "foo", "--no-bus"], "unknown name 'foo' (expected one of thesis-4.1"),
        (["run", "--rate", "1e9", "--no-bus"], "at most 2000 Hz"),
        (["run", "--rate", "1e6", "--duration", "2", "--no-bus"], "at most 2000 Hz"),
        (["run", "--rate", "nan", "--no-bus"], "--rate"),
        (["run", "--cpu", "4096", "--no-bus"], "loop.cpu: CPU 4096 is not available"),
        (["run", "--spin", "--no-bus"], 'loop.wait: "spin" needs loop.cpu'),
        (["simulate", "--scenario", "thesis-nominal", "--rate", "1e9"], "at most 100000 Hz"),
        (["simulate", "--scenario", "thesis-nominal", "--rate", "50000", "--duration", "1000"], "ticks, more than"),
    ],
)
def test_rates_names_and_cpus_are_refused_in_one_line(capsys, argv, needle):
    one_line_error(capsys, argv, needle)


def test_a_log_under_a_regular_file_fails_before_anything_moves(capsys, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    line = one_line_error(capsys, ["run", "--no-bus", "--log", str(blocker / "sub" / "run.mcap")], "cannot create")
    assert "log.mcap" in line
    assert capsys.readouterr().err == ""  # no start-up banner: nothing was built or opened


def test_rerun_spawn_without_a_display_is_one_line(capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    one_line_error(capsys, ["run", "--no-bus", "--rerun", "spawn"], "no display")


def test_a_toml_with_only_a_calibration_says_to_add_a_preset(tmp_path):
    f = tmp_path / "cal.toml"
    f.write_text("[[platform.calibration]]\npw0_us = 1500.0\n" * 6)
    with pytest.raises(ConfigError) as exc:
        load_config(f)
    assert "preset" in str(exc.value) and "name: missing" not in str(exc.value)


def test_config_errors_count_legs_from_one(tmp_path):
    f = tmp_path / "cal.toml"
    body = '[platform]\npreset = "rotary"\n' + "[[platform.calibration]]\npw0_us = 1500.0\n" * 2
    body += "[[platform.calibration]]\npw0_us = -3.0\n" + "[[platform.calibration]]\npw0_us = 1500.0\n" * 3
    f.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_config(f)
    assert "leg 3" in str(exc.value) and "[2]" not in str(exc.value)


def _gains_file(tmp_path: Path, preset: str, rate_hz: float) -> Path:
    src = (REPO / "stewart_rt" / "config" / "gains" / "rotary-500hz.toml").read_text()
    text = src.replace('preset = "rotary"', f'preset = "{preset}"').replace("rate_hz = 500.0", f"rate_hz = {rate_hz}")
    out = tmp_path / f"{preset}-{rate_hz:g}.toml"
    out.write_text(text)
    return out


def test_gains_for_another_preset_or_a_faster_loop_are_refused(capsys, tmp_path):
    one_line_error(
        capsys, ["run", "--no-bus", "--gains", str(_gains_file(tmp_path, "thesis", 500.0))], "tuned for the 'thesis'"
    )
    one_line_error(capsys, ["run", "--no-bus", "--gains", str(_gains_file(tmp_path, "rotary", 1000.0))], "refusing it")


def test_gains_tuned_for_a_slower_loop_run_with_a_warning(capsys, tmp_path):
    gains = _gains_file(tmp_path, "rotary", 250.0)
    assert main(["run", "--no-bus", "--no-realtime", "--duration", "0.2", "--gains", str(gains)]) == 0
    err = capsys.readouterr().err
    assert "warning: gains" in err and "tuned at 250 Hz" in err


def test_emulate_board_creates_the_folder_of_its_link(tmp_path):
    link = tmp_path / "not-yet" / "maestro"
    p = subprocess.Popen(
        [*CLI, "emulate-board", "--link", str(link)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        device = p.stdout.readline().strip()
        assert link.is_symlink() and os.readlink(link) == device
    finally:
        p.terminate()
        p.communicate(timeout=30)
    assert p.returncode == 0


def test_emulate_board_link_under_a_file_is_one_line(capsys, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    one_line_error(capsys, ["emulate-board", "--link", str(blocker / "maestro")], "cannot create the folder")


@pytest.mark.parametrize(("command", "reader"), [("watch", "head -c 1 >/dev/null"), ("status", "true")])
def test_a_closed_pipe_is_no_traceback(command, reader, monkeypatch):
    """`stewart-rt watch | head`: the reader leaves; the writer exits quietly, like any pipe writer."""
    monkeypatch.setenv(PORT_ENV, str(free_block()))  # a port block of its own, away from other Zenoh users
    daemon = subprocess.Popen(
        [*CLI, "run", "--no-realtime", "--name", f"pipe-{command}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for line in daemon.stderr:
            if "ready" in line:
                break
        args = ["--name", f"pipe-{command}"] + (["--rate", "0", "--timeout", "60"] if command == "watch" else [])
        shell = " ".join([*CLI, command, *args]) + f" | {reader}"
        r = subprocess.run(["bash", "-o", "pipefail", "-c", shell], capture_output=True, text=True, timeout=120)
    finally:
        daemon.kill()
        daemon.communicate(timeout=30)
    assert "Traceback" not in r.stderr and "BrokenPipeError" not in r.stderr, r.stderr


def test_a_failed_start_leaves_a_log_that_replay_does_not_call_complete(tmp_path):
    log = tmp_path / "failed.mcap"
    r = subprocess.run(
        [
            *CLI,
            "run",
            "--backend",
            "maestro",
            "--rate",
            "200",
            "--port",
            str(tmp_path / "no-board"),
            "--no-bus",
            "--log",
            str(log),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "driver" in r.stderr and "Traceback" not in r.stderr
    if log.exists():  # the recorder opened before the board was found missing
        r = subprocess.run([*CLI, "replay", str(log), "--json"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 1 and "never started" in r.stderr
        summary = json.loads(r.stdout)
        assert summary["log_complete"] is False and summary["ticks"] == 0
        assert read_log(log, warn=False).topic("/timing") == []


def test_help_lists_trajectory_and_scenario_names(capsys):
    for argv, names in (
        (["run", "--help"], ["thesis-4.1", "fig-2.10", "hold"]),
        (["simulate", "--help"], ["thesis-nominal", "probe-contact"]),
        (["tune", "--help"], ["thesis-payload-disturbance"]),
    ):
        with pytest.raises(SystemExit):
            main(argv)
        out = "".join(capsys.readouterr().out.split())  # argparse wraps lines at hyphens
        for n in names:
            assert n in out, (argv, n)


def test_bare_stewart_rt_says_what_it_does():
    r = subprocess.run(CLI, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    assert "real-time servo controller" in r.stdout and "stewart-rt run" in r.stdout


def test_the_maestro_config_says_where_it_logs():
    text = (REPO / "deploy" / "maestro.toml").read_text()
    assert "/var/log/stewart-rt" in text
    comment = [line for line in text.splitlines() if line.startswith("#") and "/var/log/stewart-rt" in line]
    assert comment, "the system log folder is used without a word"


def test_the_test_session_leaves_no_rerun_folders_behind():
    """conftest's Rerun home is removed at exit: a child interpreter that loads conftest leaves nothing."""
    before = {p.name for p in Path(tempfile.gettempdir()).glob("stewart-rt-rerun-*")}
    code = (
        "import importlib.util, sys; "
        f"spec = importlib.util.spec_from_file_location('c', {str(REPO / 'tests' / 'conftest.py')!r}); "
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); print(m._RERUN_HOME)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    made = Path(r.stdout.strip())
    assert made.name.startswith("stewart-rt-rerun-") and made.name not in before
    assert not made.exists()


def loading_heavy_modules(pid: int) -> bool:
    """numpy is mapped: the CLI is past the interpreter's start, inside main's imports."""
    with open(f"/proc/{pid}/maps") as f:
        return "numpy" in f.read()


def test_ctrl_c_while_a_command_loads_is_no_traceback():
    """The imports take seconds on a busy machine; a Ctrl-C then (or once it runs) exits 130, quietly."""
    p = subprocess.Popen([*CLI, "watch", "--timeout", "30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Before main runs (interpreter start-up, runpy), no handler of ours exists yet: under load a
    # fixed 0.3 s could land there. Press Ctrl-C once main's heavy imports have begun (bounded).
    deadline = time.monotonic() + 30
    while p.poll() is None and time.monotonic() < deadline and not loading_heavy_modules(p.pid):
        time.sleep(0.005)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err, err

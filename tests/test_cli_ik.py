"""`stewart-rt ik` and `workspace` as a user runs them: real subprocesses, JSON and exit codes."""

import json
import subprocess
import sys

import pytest


def cli(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "stewart_rt.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def test_ik_home_json_shape_and_values():
    r = cli("ik", "0", "0", "0", "0", "0", "0", "--preset", "rotary", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {
        "leg_lengths_m",
        "servo_angles_rad",
        "pulse_widths_us",
        "reachable",
        "unreachable_legs",
        "condition_number",
        "pose_error_bound",
    }
    assert out["reachable"] is True and out["unreachable_legs"] == []
    assert out["leg_lengths_m"] == pytest.approx([0.154276] * 6, abs=1e-6)
    assert out["pulse_widths_us"] == [1500.0] * 6
    assert out["servo_angles_rad"][0] == pytest.approx(0.373181, abs=1e-6)


def test_ik_unreachable_exits_nonzero_with_json():
    r = cli("ik", "0", "0", "0.2", "0", "0", "0", "--json")
    assert r.returncode == 1
    out = json.loads(r.stdout)
    assert out["reachable"] is False and out["unreachable_legs"] == [1, 2, 3, 4, 5, 6]
    assert all(p is not None for p in out["pulse_widths_us"])


def test_ik_degrees_and_negative_numbers():
    a = json.loads(cli("ik", "0", "-0.005", "0", "0", "5", "0", "--deg", "--json").stdout)
    b = json.loads(cli("ik", "0", "-0.005", "0", "0", "0.0872664626", "0", "--json").stdout)
    assert a["servo_angles_rad"] == pytest.approx(b["servo_angles_rad"], abs=1e-9)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["ik", "0", "0", "nan", "0", "0", "0"], "non-finite"),
        (["ik", "0", "0", "0"], "expected 6 values"),
        (["ik", "0", "0", "0", "0", "0", "x"], "not a number"),
        (["ik", "0", "0", "0", "0", "0", "0", "--preset", "nope"], "unknown preset"),
    ],
)
def test_ik_bad_input_is_one_line_error(args, needle):
    r = cli(*args)
    assert r.returncode == 2
    assert needle in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_ik_malformed_config_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("name = \n")
    r = cli("ik", "0", "0", "0", "0", "0", "0", "--config", str(p))
    assert r.returncode == 2 and "malformed TOML" in r.stderr and "Traceback" not in r.stderr


def test_workspace_writes_plots_and_csv(tmp_path):
    r = cli("workspace", "--preset", "rotary", "--out", str(tmp_path), "--steps", "7", "--no-progress", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    for label in ("translation", "orientation"):
        s = summary["scans"][label]
        assert 0 < s["reachable"] < s["poses"] == 7**3
        for png in s["plots"]:
            with open(png, "rb") as fh:
                assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
        with open(s["csv"]) as fh:
            lines = fh.read().splitlines()
        assert len(lines) == s["reachable"] + 1
        assert lines[0].startswith("x_m,y_m,z_m,roll_rad")


def test_ik_reports_what_the_servo_dead_band_lets_the_pose_drift():
    # a rotary platform's servos rest anywhere within ±1 µs of their pulse: on this preset that is
    # ±1.57 mrad, and the alternating pattern turns it into a third of a degree of yaw
    r = cli("ik", "0", "0", "0", "0", "0", "0", "--json")
    assert r.returncode == 0, r.stderr
    bound = json.loads(r.stdout)["pose_error_bound"]
    assert bound["actuator_error"] == pytest.approx([1.0 / (2000.0 / 3.141592653589793)] * 6)
    assert bound["rotation_pattern"] in ([1, -1, 1, -1, 1, -1], [-1, 1, -1, 1, -1, 1])
    assert 0.30 < bound["rotation_rad"] * 180 / 3.141592653589793 < 0.45
    assert bound["tip_m"] > bound["translation_m"] * 0.9
    text = cli("ik", "0", "0", "0", "0", "0", "0")
    assert "the servo's dead band, ±1 µs" in text.stdout and "° rms of tilt" in text.stdout


def test_ik_bound_on_the_thesis_platform_only_when_asked_and_a_bad_error_is_refused():
    r = cli("ik", "0", "0", "0", "0", "0", "0", "--preset", "thesis", "--json")
    assert "pose_error_bound" not in json.loads(r.stdout)  # no dead band to report on a prismatic leg
    r = cli("ik", "0", "0", "0", "0", "0", "0", "--preset", "thesis", "--json", "--actuator-error", "1e-6")
    assert json.loads(r.stdout)["pose_error_bound"]["translation_m"] == pytest.approx(9.6e-6, rel=0.02)
    r = cli("ik", "0", "0", "0", "0", "0", "0", "--actuator-error", "-1")
    assert r.returncode != 0 and "--actuator-error" in r.stderr and "Traceback" not in r.stderr

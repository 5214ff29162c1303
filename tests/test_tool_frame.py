"""The probe as the thing users command: tool-frame setpoints, pivots about a remote centre of
motion, the tool poses in telemetry and logs, and the 3D scene Foxglove draws."""

import json
import shutil
import subprocess
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sim import SimDriver
from stewart_rt.analysis.sim_export import demo_rows
from stewart_rt.config.loader import load_config, with_overrides
from stewart_rt.core.kinematics import rotation_matrix
from stewart_rt.core.tool import (
    ToolFrame,
    pivot_pose,
    platform_pose_from_tool,
    tip_position,
    tool_pose_from_platform,
)
from stewart_rt.edges.mcap_reader import read_log
from stewart_rt.edges.mcap_writer import SCENE_TOPIC, write_run
from stewart_rt.msgs import rows
from stewart_rt.msgs.foxglove import FRAME_TRANSFORM_SCHEMA, SCENE_UPDATE_SCHEMA, scene_update
from stewart_rt.msgs.messages import Setpoint, encode
from stewart_rt.rt.clock import SimulatedClock
from stewart_rt.service.daemon import Daemon

TOOL = ToolFrame(offset_m=(0.004, -0.003, 0.08))
poses = st.lists(st.floats(-0.02, 0.02), min_size=3, max_size=3).flatmap(
    lambda p: st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3).map(lambda a: np.array(p + a))
)


@settings(max_examples=200, deadline=None)
@given(poses)
def test_tool_and_platform_poses_convert_both_ways_and_put_the_tip_where_asked(pose):
    tool_pose = np.asarray(tool_pose_from_platform(pose, TOOL))
    np.testing.assert_allclose(platform_pose_from_tool(tool_pose, TOOL), pose, atol=1e-12)
    # the tip moved by exactly the tool pose's position, and turned by its angles
    from stewart_rt.config.loader import load_preset

    platform = load_preset("rotary")
    moved = tip_position(platform, pose, TOOL) - tip_position(platform, np.zeros(6), TOOL)
    np.testing.assert_allclose(moved, tool_pose[:3], atol=1e-12)
    np.testing.assert_allclose(rotation_matrix(*tool_pose[3:]), rotation_matrix(*pose[3:]), atol=1e-12)


def test_a_pivot_keeps_its_centre_still_at_the_end_pose(rotary):
    centre = tip_position(rotary, np.zeros(6), TOOL)
    end = pivot_pose(rotary, np.zeros(6), centre, np.radians([10.0, 0.0, 0.0]))
    assert np.linalg.norm(tip_position(rotary, end, TOOL) - centre) < 1e-12
    assert end[3] == pytest.approx(np.radians(10.0))


def _daemon(**sections):
    base = {"bus": {"enabled": False}, "loop": {"realtime": False, "rate_hz": 500.0}}
    base.update(sections)
    return Daemon(with_overrides(load_config(None), **base), clock=SimulatedClock())


def _tips(daemon, batch, tool):
    desired = batch.floats[:, rows.ROW_SLICES["desired_pose"]]
    measured = batch.floats[:, rows.ROW_SLICES["measured_pose"]]
    tip_d = np.array([tip_position(daemon.platform, p, tool) for p in desired])
    tip_m = np.array([tip_position(daemon.platform, p, tool) for p in measured if np.all(np.isfinite(p))])
    return tip_d, tip_m


class TruthRecordingSim(SimDriver):
    """The real sim backend, also keeping the plant's true pose after every write (the measured
    pose carries the pot noise; the tip's real motion is what the patient feels)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.true_poses: list[np.ndarray] = []

    on_write = None  # called with the count of writes so far (a test's hook into the run)

    def _write(self, pulse_widths_us, efforts):
        super()._write(pulse_widths_us, efforts)
        self.true_poses.append(np.array(self.plant.state().pose))
        if self.on_write is not None:
            self.on_write(len(self.true_poses))


@pytest.mark.parametrize(
    "plant_options",
    [{}, {"body_com_offset_m": (0.0, 0.0, 0.05)}, {"inertia_scale": 1.3}],
    ids=["nominal", "com-5cm-high", "inertia-x1.3"],
)
def test_a_ten_degree_pivot_in_the_simulator_moves_the_tip_less_than_a_tenth_of_a_millimetre(plant_options):
    # The plan keeps the tip still exactly; what the plant adds is tracking error, under the
    # daemon's own one-tick delay. With the shipped default set (tuned for noisy pots) that is
    # 0.14-0.15 mm; with the set for ideal sensors, which the simulator's default sensors are,
    # 0.05-0.07 mm, also on the plants the controller does not know (a payload centre of mass
    # 5 cm high was held out of that set's tuning, and this roll pivot too: docs/control.md).
    from sim_plant import Plant

    cfg = with_overrides(
        load_config(None),
        bus={"enabled": False},
        loop={"realtime": False, "rate_hz": 500.0},
        controller={"gains": "rotary-ideal-500hz"},
    )
    clock = SimulatedClock()
    plant = Plant(cfg.platform, physics_dt=1 / 2000, pulse_period_s=cfg.backend.servo_pulse_period_s, **plant_options)
    driver = TruthRecordingSim(cfg.backend, cfg.platform, 500.0, clock=clock, plant=plant)
    d = Daemon(cfg, driver=driver, clock=clock)
    reader = d.ring.reader(from_start=True)
    pivot = Setpoint(seq=1, stamp_ns=d.clock.wall_ns(), pose=[0, 0, 0, float(np.radians(10.0)), 0, 0], kind="pivot")
    assert d.submit_setpoint(pivot), d.last_rejection
    summary = d.run(duration_s=3.0)
    batch = reader.read_from_non_rt()
    running = batch.ints[:, rows.ROW_INT_INDEX["tick"]] < 3.0 * 500  # before the park at the end
    desired = batch.floats[running, rows.ROW_SLICES["desired_pose"]]
    assert desired[:, 3].max() == pytest.approx(np.radians(10.0), abs=1e-6)  # it really turned 10°
    home_tip = tip_position(d.platform, np.zeros(6), d.tool)
    planned = np.array([tip_position(d.platform, p, d.tool) for p in desired])
    assert np.max(np.linalg.norm(planned - home_tip, axis=1)) < 1e-9  # the plan keeps the tip still
    true_tip = np.array([tip_position(d.platform, p, d.tool) for p in driver.true_poses[: len(desired)]])
    assert np.max(np.linalg.norm(true_tip - home_tip, axis=1)) < 1e-4  # and so does the plant
    assert summary.setpoints_accepted == 1


def test_with_ten_bit_pots_the_default_set_pivots_the_tip_within_half_a_millimetre():
    # Realistic pots (sim_plant.realistic_sensors: 10 bits, 1 ms latency) and the daemon's own
    # one-tick delay. One count on one servo moves the tip 0.16-0.22 mm, so 0.1 mm is below what
    # these sensors resolve (docs/control.md, "Servo command"). The servo command built on α_meas
    # fed the pot noise into the command: 1.9 mm; built on α_d (the shipped default): 0.43 mm.
    from sim_plant import Plant, realistic_sensors

    cfg = with_overrides(load_config(None), bus={"enabled": False}, loop={"realtime": False, "rate_hz": 500.0})
    clock = SimulatedClock()
    plant = Plant(cfg.platform, seed=3, physics_dt=1 / 2000, pulse_period_s=cfg.backend.servo_pulse_period_s,
                  sensors=realistic_sensors(cfg.platform))  # fmt: skip
    driver = TruthRecordingSim(cfg.backend, cfg.platform, 500.0, clock=clock, plant=plant)
    d = Daemon(cfg, driver=driver, clock=clock)
    settle = 500  # ticks at home before the pivot: the tip's start is where the settled platform holds it
    accepted = []

    def pivot_once_settled(writes: int) -> None:
        if writes == settle:
            pivot = Setpoint(
                seq=1, stamp_ns=d.clock.wall_ns(), pose=[0, 0, 0, float(np.radians(10.0)), 0, 0], kind="pivot"
            )
            accepted.append(d.submit_setpoint(pivot))

    driver.on_write = pivot_once_settled
    d.run(duration_s=4.0)
    true_tip = np.array([tip_position(d.platform, p, d.tool) for p in driver.true_poses[: 4 * 500]])
    moved = np.linalg.norm(true_tip[settle:] - true_tip[settle - 1], axis=1)
    assert d.control.controller.commands_about_reference
    assert np.max(np.array(driver.true_poses)[:, 3]) > np.radians(9.5)  # the probe really turned
    assert 0 < np.max(moved) < 5e-4
    assert accepted == [True]


def test_a_tool_frame_setpoint_moves_the_tip_not_the_platform_origin():
    d = _daemon()
    reader = d.ring.reader(from_start=True)
    target = [0.0, 0.0, 0.0, 0.1, 0.0, 0.0]  # turn the probe about its own tip
    assert d.submit_setpoint(Setpoint(seq=1, stamp_ns=d.clock.wall_ns(), pose=target, frame="tool"))
    d.run(duration_s=1.5)
    batch = reader.read_from_non_rt()
    running = batch.ints[:, rows.ROW_INT_INDEX["tick"]] < 1.5 * 500
    last = batch.floats[running][-1]
    desired = last[rows.ROW_SLICES["desired_pose"]]
    np.testing.assert_allclose(tool_pose_from_platform(desired, d.tool), target, atol=1e-9)
    assert abs(desired[1]) > 1e-3  # the platform origin had to move for the tip to stay


def test_a_pivot_that_leaves_the_envelope_is_rejected_with_its_reason():
    d = _daemon()
    bad = Setpoint(seq=1, stamp_ns=d.clock.wall_ns(), pose=[0, 0, 0, 0.6, 0, 0], kind="pivot")
    assert not d.submit_setpoint(bad)
    assert d.last_rejection.startswith("out_of_envelope")
    shifted = Setpoint(seq=2, stamp_ns=d.clock.wall_ns(), pose=[0.01, 0, 0, 0.1, 0, 0], kind="pivot")
    assert not d.submit_setpoint(shifted)
    assert d.last_rejection.startswith("invalid") and "x, y, z must be 0" in d.last_rejection


def test_telemetry_carries_the_tip_poses(rotary):
    ints, floats = demo_rows(rotary, 3, with_measured_pose=True)
    t = rows.telemetry_from_row(ints[1], floats[1], TOOL)
    np.testing.assert_allclose(t.tool_pose_desired, tool_pose_from_platform(t.desired_pose, TOOL))
    np.testing.assert_allclose(t.tool_pose_measured, tool_pose_from_platform(t.measured_pose, TOOL))
    assert json.loads(encode(t))["tool_pose_desired"] == pytest.approx(t.tool_pose_desired)


def test_the_log_carries_the_tool_channel_and_a_scene_locked_to_the_tf_frames(tmp_path, rotary):
    ints, floats = demo_rows(rotary, 1500, with_measured_pose=True)
    write_run(tmp_path / "scene.mcap", ints, floats, platform=rotary, tool=TOOL)
    log = read_log(tmp_path / "scene.mcap")
    tool_msgs = log.topic("/tool")
    assert len(tool_msgs) == 1500 and tool_msgs[0].data["tool_pose_measured"] is not None
    scenes = log.topic(SCENE_TOPIC)
    assert len(scenes) == 2  # 1.5 s of rows: one at the start, one a second later
    frames_logged = {m.data["child_frame_id"] for m in log.topic("/tf")} | {"base"}
    for entity in scenes[0].data["entities"]:
        assert entity["frame_locked"] and entity["frame_id"] in frames_logged
    ids = {e["id"] for e in scenes[0].data["entities"]}
    assert {"base", "plate", "probe", "ghost", "servos"} <= ids and {f"rod{i}" for i in range(1, 7)} <= ids


def _foxglove_schema(name: str) -> dict:
    """Foxglove's own published JSON schema, from the @foxglove/schemas package .ci/run installs."""
    package = Path(__file__).resolve().parents[1] / ".ci" / "node" / "node_modules" / "@foxglove" / "schemas"
    node = shutil.which("node")
    if node is None or not package.exists():
        pytest.skip("needs node and @foxglove/schemas (bash .ci/run installs them)")
    script = f"process.stdout.write(JSON.stringify(require({str(package / 'jsonschema')!r})[{name!r}]))"
    return json.loads(subprocess.run([node, "-e", script], capture_output=True, text=True, check=True).stdout)


@pytest.mark.parametrize("preset", ["rotary", "thesis"])
def test_scene_updates_validate_against_foxglove_published_schema(preset, request):
    platform = request.getfixturevalue(preset)
    message = scene_update(platform, TOOL, 1_765_000_000_123_456_789)
    jsonschema.validate(message, _foxglove_schema("SceneUpdate"))
    jsonschema.validate(message, SCENE_UPDATE_SCHEMA)  # and against the schema the log embeds


def test_our_embedded_foxglove_schemas_accept_what_foxglove_accepts_and_name_the_same_fields():
    theirs = _foxglove_schema("SceneUpdate")
    entity_theirs = theirs["properties"]["entities"]["items"]
    entity_ours = SCENE_UPDATE_SCHEMA["properties"]["entities"]["items"]
    assert set(entity_ours["properties"]) == set(entity_theirs["properties"])
    assert SCENE_UPDATE_SCHEMA["title"] == theirs["title"] == "foxglove.SceneUpdate"
    ft = _foxglove_schema("FrameTransform")
    assert set(FRAME_TRANSFORM_SCHEMA["properties"]) == set(ft["properties"])


def _layout_leaves(node):
    if isinstance(node, str):
        yield node
    else:
        yield from _layout_leaves(node["first"])
        yield from _layout_leaves(node["second"])


def test_the_shipped_foxglove_layout_shows_only_topics_and_fields_the_logs_have(tmp_path, rotary):
    layout = json.loads((Path(__file__).resolve().parents[1] / "deploy" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    assert set(_layout_leaves(layout["layout"])) == set(panels)
    ints, floats = demo_rows(rotary, 200, with_measured_pose=True)
    write_run(tmp_path / "l.mcap", ints, floats, platform=rotary, tool=TOOL)
    log = read_log(tmp_path / "l.mcap")
    written = {topic for topic, n in log.counts().items() if n}
    assert set(panels["3D!platform"]["topics"]) <= written
    for key, panel in panels.items():
        for path in panel.get("paths", []):
            topic, _, rest = path["value"].partition(".")
            field, _, index = rest.partition("[")
            sample = log.topic(topic)[-1].data
            assert isinstance(sample[field][int(index.rstrip("]"))], float), (key, path["value"])
        if "topicPath" in panel:
            assert panel["topicPath"] in {"/status", "/events"}


def test_ik_in_the_tool_frame_prints_the_platform_pose_that_puts_the_tip_there(capsys):
    from stewart_rt.cli import main

    assert main(["ik", "0", "0", "0", "0.1", "0", "0", "--frame", "tool", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["tool_pose"] == pytest.approx([0, 0, 0, 0.1, 0, 0])
    np.testing.assert_allclose(out["platform_pose"], platform_pose_from_tool([0, 0, 0, 0.1, 0, 0], ToolFrame()))
    assert out["reachable"] and len(out["servo_angles_rad"]) == 6


def test_the_tool_workspace_maps_pivots_about_the_tip(rotary):
    from stewart_rt.analysis.workspace import scan

    angles = np.radians(np.linspace(-20, 20, 9))
    zero = np.zeros(1)
    pivots = scan(rotary, ("roll", "pitch", "yaw"), (angles, angles, zero), tool=TOOL)
    about_origin = scan(rotary, ("roll", "pitch", "yaw"), (angles, angles, zero))
    # the platform poses checked are pivots: the tip stays at its home position in every one
    home_tip = tip_position(rotary, np.zeros(6), TOOL)
    for pose in pivots.platform_points:
        assert np.linalg.norm(tip_position(rotary, pose, TOOL) - home_tip) < 1e-12
    # pivoting about a tip 8 cm away needs translation too, so it reaches less than turning in place
    assert 0 < pivots.reachable.sum() < about_origin.reachable.sum()

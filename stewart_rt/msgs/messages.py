"""Every message stewart-rt sends or takes, defined once (docs/interfaces.md).

msgspec Structs give the JSON codec, validation and the JSON Schemas (published in
``stewart_rt/msgs/schemas/`` and embedded in MCAP channels) from one definition. msgspec decodes and
validates a setpoint in a few µs, against tens of µs for json + hand-written checks
(bench/bench_messages.py).

The loop never builds these objects: it writes fixed-layout rows into a
:class:`stewart_rt.rt.handoff.RowRing` (the layout and its codec are in :mod:`stewart_rt.msgs.rows`),
and publisher and logger threads turn rows into these messages.

Run ``python -m stewart_rt.msgs.messages`` to regenerate the schema files.
"""

from __future__ import annotations

import json
import sys
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

SCHEMA_VERSION = 1

Vec6 = Annotated[list[float], msgspec.Meta(min_length=6, max_length=6, description="one value per leg or pose axis")]
Flags6 = Annotated[list[bool], msgspec.Meta(min_length=6, max_length=6)]
Pose6 = Annotated[
    list[float],
    msgspec.Meta(min_length=6, max_length=6, description="[x, y, z, roll, pitch, yaw] relative to home, m and rad"),
]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3, description="x, y, z in the base frame, m")]
NonNegInt = Annotated[int, msgspec.Meta(ge=0)]

#: Every input integer is bounded at decode so it fits the int64 telemetry rows (issue 16: a seq of
#: 2^63 once killed the loop). Sequence numbers stay below 2^53 so JSON clients that hold numbers as
#: doubles (JavaScript) keep them exact; µs since the epoch, the CLI's default, is about 2^50.
MAX_SEQ = 2**53 - 1
MAX_STAMP_NS = 2**63 - 1
Seq = Annotated[int, msgspec.Meta(ge=0, le=MAX_SEQ, description="per-source sequence number, 0 to 2^53-1")]
StampNs = Annotated[int, msgspec.Meta(ge=0, le=MAX_STAMP_NS, description="ns since the epoch (int64)")]
#: Who published: short, so a flood of unique sources cannot grow the daemon's tables (issue 16).
MAX_SOURCE_CHARS = 64
MAX_REASON_CHARS = 200
Source = Annotated[str, msgspec.Meta(max_length=MAX_SOURCE_CHARS)]
#: Inputs larger than this are refused before any decoding (docs/zenoh.md, "Payload limits"). A
#: setpoint is about 150 bytes; the limit leaves room for a velocity, long floats and a note.
MAX_INPUT_PAYLOAD_BYTES = 4096

#: Daemon states, in the order of their integer codes in telemetry rows.
STATES = ("starting", "running", "holding", "homing", "estop", "fault", "stopped", "warming up")
State = Literal["starting", "running", "holding", "homing", "estop", "fault", "stopped", "warming up"]

EVENT_KINDS = (
    "rejection",
    "fault",
    "estop",
    "release",
    "watchdog",
    "reconnect",
    "mode",
    "info",
)
EventKind = Literal["rejection", "fault", "estop", "release", "watchdog", "reconnect", "mode", "info"]

REJECTION_REASONS = (
    "malformed",
    "schema_version",
    "invalid",
    "non_finite",
    "out_of_envelope",
    "unreachable",
    "near_singular",
    "stale",
    "out_of_order",
    "estop",
    "oversized",
    "dropped",
)


class _Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=True, omit_defaults=True):
    # Fields left at their default (an absent optional, None) are omitted from the JSON, so that
    # schemas describe optional fields rather than null unions (MCAP viewers reject those). The
    # version is a factory default so it is always written; bounded like every input integer.
    schema_version: Annotated[int, msgspec.Meta(ge=0, le=2**31 - 1)] = msgspec.field(
        default_factory=lambda: SCHEMA_VERSION
    )


# ---------------------------------------------------------------------------
# Inputs


class Setpoint(_Message):
    """A pose target for the platform (``stewart/<name>/cmd/setpoint``).

    ``frame``: ``home`` (the platform frame's pose relative to home) or ``tool`` (the probe tip's
    pose relative to its home pose; docs/zenoh.md). ``kind``: ``pose`` (move to ``pose``) or
    ``pivot`` (rotate the probe by ``pose[3:6]`` about ``about_m``, keeping that point still;
    ``pose[:3]`` must be 0; ``about_m`` defaults to the tip where it is now).
    """

    seq: Seq
    stamp_ns: StampNs
    pose: Pose6
    velocity: Vec6 | None = None  # pose rate, m/s and rad/s; None = come to rest at the pose
    frame: Literal["home", "tool"] = "home"
    kind: Literal["pose", "pivot"] = "pose"
    about_m: Vec3 | None = None  # a pivot's fixed point, base frame, m
    source: Source = ""


class EStop(_Message):
    """Engage the e-stop (``engage=true`` on ``stewart/<name>/cmd/estop``) or release it
    (``engage=false`` on ``stewart/<name>/cmd/release``, a key an ACL can keep for the operator)."""

    stamp_ns: StampNs
    engage: bool
    source: Source = ""
    reason: Annotated[str, msgspec.Meta(max_length=MAX_REASON_CHARS)] = ""


class PoseMeasured(_Message):
    """A platform pose from an external tracker (``stewart/<name>/state/pose_measured``)."""

    stamp_ns: StampNs
    pose: Pose6
    source: Source = ""


# ---------------------------------------------------------------------------
# Outputs


class LoopTiming(msgspec.Struct, kw_only=True):
    """Loop timing of one tick and the run so far."""

    period_us: float
    lateness_us: float
    compute_us: float
    missed_deadlines: NonNegInt


class Telemetry(_Message, kw_only=True):
    """One control tick (``stewart/<name>/state/telemetry``). Arrays are per leg, in actuator units
    (rad of servo angle on rotary platforms, m of leg length on prismatic ones)."""

    tick: NonNegInt
    stamp_ns: NonNegInt
    state: State
    setpoint_seq: int
    setpoint_pose: Pose6
    desired_pose: Pose6
    measured_pose: Pose6 | None = None  # omitted when not measured
    q_desired: Vec6
    qd_desired: Vec6
    q_measured: Vec6 | None = None
    error: Vec6
    error_rate: Vec6
    error_integral: Vec6
    sliding_surface: Vec6
    twisting_state: Vec6
    effort: Vec6
    pulse_widths_us: Vec6 | None = None  # omitted on an effort-driven backend
    clamped: Flags6
    timing: LoopTiming
    tool_pose_desired: Pose6 | None = None  # the probe tip's pose relative to its home pose
    tool_pose_measured: Pose6 | None = None


class Counters(msgspec.Struct, kw_only=True):
    ticks: NonNegInt = 0
    missed_deadlines: NonNegInt = 0
    setpoints_accepted: NonNegInt = 0
    setpoints_rejected: NonNegInt = 0  # every refused setpoint, oversized and dropped ones included
    poses_rejected: NonNegInt = 0  # tracker poses refused (stamp, plausibility, size, too old to compare)
    poses_fused: NonNegInt = 0  # tracker poses that corrected the board's readings (TrackerFusion)
    estops_engaged: NonNegInt = 0  # engage messages taken (each one reaches the loop)
    releases_refused: NonNegInt = 0  # stale, unstamped or racing releases
    telemetry_dropped: NonNegInt = 0
    log_dropped: NonNegInt = 0
    driver_faults: NonNegInt = 0


class TimingStats(msgspec.Struct, kw_only=True):
    lateness_p50_us: float = 0.0
    lateness_p99_us: float = 0.0
    lateness_max_us: float = 0.0
    compute_p50_us: float = 0.0
    compute_p99_us: float = 0.0
    compute_max_us: float = 0.0
    control_p50_us: float = 0.0  # compute without driver I/O (on the sim backend: without the physics)
    control_p99_us: float = 0.0


class Status(_Message):
    """Daemon status (``stewart/<name>/state/status``: on change and at 1 Hz; also a queryable)."""

    stamp_ns: NonNegInt
    name: str
    state: State
    controller: str
    backend: str
    closed_loop: bool
    feedback: str  # where closed-loop feedback comes from, or why there is none
    realtime: str  # what scheduling the loop got
    rate_hz: float
    faults: list[str] = []
    last_rejection: str | None = None
    estop: bool = False
    counters: Counters = msgspec.field(default_factory=Counters)
    timing: TimingStats = msgspec.field(default_factory=TimingStats)
    # what tracker poses add to the board's readings (rad or m per actuator): its calibration error
    tracker_correction: Vec6 | None = None


class Event(_Message):
    """Something that happened: a rejection, fault, e-stop, watchdog action, reconnect, mode change."""

    stamp_ns: NonNegInt
    tick: int
    kind: EventKind
    message: str
    reason: str | None = None  # for rejections: one of REJECTION_REASONS


#: Events every log and subscriber must get, whatever floods the rest (issue 16): the hand-off
#: gives them a lane a flood of rejection summaries cannot push them out of (docs/architecture.md).
CRITICAL_EVENT_KINDS: frozenset[str] = frozenset({"fault", "estop", "release", "watchdog", "reconnect", "mode"})


def is_critical_event(event: Event) -> bool:
    return event.kind in CRITICAL_EVENT_KINDS


MESSAGE_TYPES: dict[str, type[msgspec.Struct]] = {
    "setpoint": Setpoint,
    "estop": EStop,
    "pose_measured": PoseMeasured,
    "telemetry": Telemetry,
    "status": Status,
    "event": Event,
}

#: MCAP splits telemetry into one channel per stream (docs/interfaces.md); each lists Telemetry fields.
TELEMETRY_CHANNELS: dict[str, tuple[str, ...]] = {
    "setpoint": ("setpoint_seq", "setpoint_pose"),
    "reference": ("desired_pose", "q_desired", "qd_desired"),
    "measured": ("measured_pose", "q_measured"),
    "error": ("error", "error_rate", "error_integral"),
    "sliding_surface": ("sliding_surface", "twisting_state"),
    "effort": ("effort",),
    "pulses": ("pulse_widths_us", "clamped"),
    "timing": ("state", "timing"),
    "tool": ("tool_pose_desired", "tool_pose_measured"),
}


def _channel_struct(channel: str, names: tuple[str, ...]) -> type[msgspec.Struct]:
    hints = typing.get_type_hints(Telemetry, include_extras=True)
    # An optional stream (None when not measured) gets a None default: omitted, not null.
    fields = [
        (n, hints[n], None) if type(None) in typing.get_args(hints[n]) else (n, hints[n])
        for n in ("tick", "stamp_ns", *names)
    ]
    title = "".join(p.capitalize() for p in channel.split("_")) + "Sample"
    return msgspec.defstruct(title, fields, kw_only=True, module=__name__, omit_defaults=True)


CHANNEL_TYPES: dict[str, type[msgspec.Struct]] = {c: _channel_struct(c, n) for c, n in TELEMETRY_CHANNELS.items()}


class MessageError(ValueError):
    """A payload that cannot be accepted; ``reason`` is one of REJECTION_REASONS."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


class _VersionOnly(msgspec.Struct):
    schema_version: int = SCHEMA_VERSION


_decoders = {t: msgspec.json.Decoder(t) for t in MESSAGE_TYPES.values()}
_version_decoder = msgspec.json.Decoder(_VersionOnly)
_encoder = msgspec.json.Encoder()


def decode(kind: type[msgspec.Struct], payload: bytes | str, max_bytes: int | None = None) -> Any:
    """Decode and validate a JSON payload, raising :class:`MessageError` with a reason.

    With ``max_bytes``, a longer payload is refused (``oversized``) before any parsing. Error texts
    are cut to :data:`MAX_REASON_CHARS`: they never quote a hostile payload at length.
    """
    if max_bytes is not None and len(payload) > max_bytes:
        raise MessageError("oversized", f"payload of {len(payload)} bytes over the {max_bytes}-byte limit")
    try:
        msg: Any = _decoders[kind].decode(payload)
    except RecursionError:
        raise MessageError("malformed", "malformed JSON: nested too deeply") from None
    except msgspec.ValidationError as exc:
        version = _peek_version(payload)
        if version is not None and version != SCHEMA_VERSION:
            raise MessageError(
                "schema_version", f"schema_version {version} is not supported (expected {SCHEMA_VERSION})"
            ) from None
        # JSON has no NaN; an overflowing literal such as 1e999 is how a non-finite value arrives.
        reason = "non_finite" if "out of range" in str(exc) else "invalid"
        raise MessageError(reason, _short(f"invalid {kind.__name__}: {exc}")) from None
    except msgspec.DecodeError as exc:
        raise MessageError("malformed", _short(f"malformed JSON: {exc}")) from None
    if msg.schema_version != SCHEMA_VERSION:
        raise MessageError(
            "schema_version", f"schema_version {msg.schema_version} is not supported (expected {SCHEMA_VERSION})"
        )
    return msg


def _short(text: str) -> str:
    return text if len(text) <= MAX_REASON_CHARS else text[: MAX_REASON_CHARS - 1] + "…"


def _peek_version(payload: bytes | str) -> int | None:
    try:
        return _version_decoder.decode(payload).schema_version
    except (msgspec.ValidationError, msgspec.DecodeError, RecursionError):
        return None


def encode(msg: msgspec.Struct) -> bytes:
    """JSON bytes of a message."""
    return _encoder.encode(msg)


def json_schema(kind: type[msgspec.Struct]) -> dict[str, Any]:
    """A self-contained JSON Schema (draft 2020-12) for a message type, in the subset every MCAP
    viewer parses: an object root, definitions inlined (no ``$ref``), optional fields as absent
    properties (no ``anyOf`` with null), and enums that say their type."""
    generated = msgspec.json.schema(kind)
    schema = viewer_schema(generated)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$comment"] = f"stewart-rt message schema, schema_version {SCHEMA_VERSION}"
    return schema


def viewer_schema(schema: dict[str, Any]) -> dict[str, Any]:
    """msgspec's schema rewritten into the subset Foxglove and Lichtblick parse (see json_schema)."""
    defs = schema.get("$defs", {})

    def rewrite(node: Any) -> Any:
        if isinstance(node, list):
            return [rewrite(x) for x in node]
        if not isinstance(node, dict):
            return node
        if "$ref" in node:
            target = defs[node["$ref"].rsplit("/", 1)[-1]]
            return rewrite({**target, **{k: v for k, v in node.items() if k != "$ref"}})
        if "anyOf" in node:
            options = [o for o in node["anyOf"] if o.get("type") != "null"]
            if len(options) == 1:  # X | None: an optional X
                rest = {k: v for k, v in node.items() if k not in ("anyOf", "default")}
                return rewrite({**options[0], **rest})
        out = {k: rewrite(v) for k, v in node.items() if k != "$defs"}
        if "enum" in out and "type" not in out:
            values = out["enum"]
            if all(isinstance(v, str) for v in values):
                out["type"] = "string"
            elif all(isinstance(v, bool) for v in values):
                out["type"] = "boolean"
            elif all(isinstance(v, int) for v in values):
                out["type"] = "integer"
            else:
                out["type"] = "number"
        if "default" in out and out["default"] is None:
            del out["default"]
        return out

    return rewrite(schema)


def all_schemas() -> dict[str, dict[str, Any]]:
    """Schemas of every message and of every MCAP telemetry channel."""
    out = {name: json_schema(t) for name, t in MESSAGE_TYPES.items()}
    out.update({f"channel-{c}": json_schema(t) for c, t in CHANNEL_TYPES.items()})
    return out


SCHEMA_DIR = Path(__file__).parent / "schemas"


def write_schemas(folder: Path = SCHEMA_DIR) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, schema in all_schemas().items():
        p = folder / f"{name}.schema.json"
        p.write_text(json.dumps(schema, indent=2, sort_keys=True) + "\n")
        paths.append(p)
    return paths


def channel_messages(t: Telemetry) -> dict[str, msgspec.Struct]:
    """Split one Telemetry into its MCAP channel messages (TELEMETRY_CHANNELS)."""
    return {
        c: kind(tick=t.tick, stamp_ns=t.stamp_ns, **{n: getattr(t, n) for n in TELEMETRY_CHANNELS[c]})
        for c, kind in CHANNEL_TYPES.items()
    }


if __name__ == "__main__":  # pragma: no cover - a maintenance command
    for path in write_schemas(Path(sys.argv[1]) if len(sys.argv) > 1 else SCHEMA_DIR):
        print(path)

"""`stewart-rt status [--name N|'*']`: ask a daemon's ``status`` queryable (docs/interfaces.md).

Exit 0 with an answer, 1 when no daemon answered within ``--timeout``. ``--json`` prints the
Status message (for ``--name '*'``, an object of them by platform name).
"""

from __future__ import annotations

import argparse
import sys
import time

from stewart_rt.cli.common import CliError, print_json


def register(p: argparse.ArgumentParser) -> None:
    from stewart_rt.edges.zenoh_config import add_zenoh_args

    p.add_argument("--name", default="stewart", help="platform name, or '*' for every platform (default stewart)")
    p.add_argument("--timeout", type=float, default=3.0, metavar="S", help="wait up to S s for answers (default 3)")
    p.add_argument("--json", action="store_true", help="print the status as JSON")
    add_zenoh_args(p)


def run(args: argparse.Namespace) -> int:
    import msgspec
    import zenoh

    from stewart_rt.cli.watch import format_line
    from stewart_rt.edges.zenoh_bus import Keys, discover_platforms, validate_name
    from stewart_rt.edges.zenoh_config import ZenohConfigError, client_session_from_args, reach_hint, wait_for_match
    from stewart_rt.msgs.messages import MessageError, Status, decode

    try:
        keys = Keys(validate_name(args.name, wildcard=True))
    except ValueError as exc:
        raise CliError(f"--name: {exc}") from None
    if not args.timeout > 0:
        raise CliError("--timeout: must be positive")
    try:
        session = client_session_from_args(args)
    except ZenohConfigError as exc:
        raise CliError(str(exc)) from None
    answers: dict[str, Status] = {}
    errors: list[str] = []
    deadline = time.monotonic() + args.timeout
    try:
        if args.name == "*":
            # Gossip connects us to the daemons one by one: learn who is alive, then ask each.
            names = discover_platforms(session, args.timeout)
        else:
            querier = session.declare_querier(keys.query_status)
            names = [args.name] if wait_for_match(querier, args.timeout) else []
            querier.undeclare()
        for name in names:
            remaining = max(0.1, deadline - time.monotonic())
            for reply in session.get(Keys(name).query_status, target=zenoh.QueryTarget.ALL, timeout=remaining):
                if reply.ok is None:
                    errors.append(reply.err.payload.to_string())
                    continue
                try:
                    st = decode(Status, reply.ok.payload.to_bytes())
                except MessageError as exc:
                    errors.append(f"{reply.ok.key_expr}: {exc}")
                    continue
                answers[st.name] = st
    finally:
        session.close()
    for e in errors:
        print(f"stewart-rt status: error reply: {e}", file=sys.stderr)
    if not answers:
        raise CliError(
            f"no daemon answered on {keys.query_status} ({reach_hint(args)}, waited {args.timeout:g} s)", exit_code=1
        )
    if args.json:
        if args.name == "*":
            print_json({n: msgspec.to_builtins(s) for n, s in sorted(answers.items())})
        else:
            print_json(msgspec.to_builtins(answers[args.name]))
    else:
        for n, st in sorted(answers.items()):
            print(format_line(n, "status", st))
            print(f"{n}  feedback: {st.feedback}; realtime: {st.realtime}")
            if st.tracker_correction is not None:  # the readings' calibration error, as the tracker sees it
                mrad = " ".join(f"{v * 1e3:+.2f}" for v in st.tracker_correction)
                fused = st.counters.poses_fused
                print(f"{n}  tracker correction ({fused} poses): {mrad} mrad on servo arms, mm on legs")
    return 0

"""The bag verbs: record, info, recover, play."""
from __future__ import annotations

import argparse
import os
import sys
import time
from datetime import datetime
from pathlib import Path

from ..graph_util import DEFAULT_QOS_DEPTH, non_negative_float, positive_float
from .common import STORAGES, BagError
from .play import play_bag
from .read import bag_info, format_info
from .record import BagRecorder
from .recover import recover_bag

DRAIN_MAX_S = 10.0


def _default_bag_name() -> str:
    return datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


def _cmd_record(args: argparse.Namespace, extra: list[str]) -> int:
    import re

    from ..graph_util import cli_node, spin_until, stop_on_signals
    if args.all == bool(args.topics):
        raise BagError("bag record: give either -a/--all or a list of topics")
    exclude = re.compile(args.exclude).search if args.exclude else None
    out = Path(args.output or _default_bag_name())
    if not args.shared_memory:
        from ..dds import read_over_udp_loopback
        if read_over_udp_loopback():    # before rclpy.init: the participant reads it then
            print("[bag record] one host: reading over UDP on 127.0.0.1 (--shared-memory: the default transports)",
                  file=sys.stderr, flush=True)
    from ..supervisor import namespace_ros_args
    ros_args = namespace_ros_args(args.namespace)
    with stop_on_signals() as stop, cli_node(args.node_name, use_sim_time=args.use_sim_time,
                                              args=["--ros-args", *ros_args] if ros_args else None,
                                              unique=not args.exact_node_name) as node:
        recorder = BagRecorder(node, out, None if args.all else args.topics, args.storage,
                               exclude=exclude, include_hidden=args.include_hidden,
                               qos_depth=args.qos_depth, progress=args.progress,
                               ready_topics=args.ready_topics, diagnostics=args.diagnostics)
        print(f"[bag record] recording to {out} ({args.storage}); Ctrl-C to stop", file=sys.stderr,
              flush=True)
        start = time.monotonic()
        try:
            spin_until(node, lambda: stop.is_set() or (
                args.duration is not None and time.monotonic() - start >= args.duration))
            drain(node, recorder, args.drain_quiet)
        finally:
            counts = recorder.stop()
    for topic, count in sorted(counts.items()):
        print(f"{topic}: {count}")
    for topic, reason in sorted(recorder.skipped.items()):
        print(f"[bag record] not recorded {topic}: {reason}", file=sys.stderr)
    for topic in recorder.missing:
        print(f"[bag record] never appeared: {topic}", file=sys.stderr)
    lost = {t: n for t, n in recorder.lost().items() if n}
    for topic, n in sorted(lost.items()):
        print(f"[bag record] LOST {n} messages of {topic} (DDS sequence gaps)", file=sys.stderr)
    return 0


def drain(node, recorder: BagRecorder, quiet_s: float, max_s: float = DRAIN_MAX_S) -> None:
    """After the stop: take what the readers still hold until nothing came for ``quiet_s``."""
    from ..graph_util import spin_until
    if quiet_s <= 0:
        return
    deadline = time.monotonic() + max_s
    last = recorder.counts
    while time.monotonic() < deadline and node.context.ok():
        spin_until(node, timeout_s=quiet_s)
        now = recorder.counts
        if now == last:
            return
        last = now


def _cmd_info(args: argparse.Namespace, extra: list[str]) -> int:
    print(format_info(bag_info(args.bag, recover=not args.no_recover)))
    return 0


def _cmd_recover(args: argparse.Namespace, extra: list[str]) -> int:
    report = recover_bag(args.bag)
    if report is None:
        print(f"{args.bag}: intact (metadata.yaml present), nothing to do")
    else:
        print(f"{args.bag}: recovered {report.messages} messages "
              f"({', '.join(f'{t}: {n}' for t, n in sorted(report.topics.items()))}); "
              f"{report.dropped_bytes} trailing bytes dropped; original kept as {report.original.name}")
    return 0


def _cmd_play(args: argparse.Namespace, extra: list[str]) -> int:
    from ..graph_util import cli_node, stop_on_signals
    from ..view import VIEW_DISCOVERY_S, start_view_process, stop_view_process
    # --view: the live view (omniguide_cli.view) beside the playback, in a process of its own;
    # playback waits for it to subscribe (at most VIEW_DISCOVERY_S unless told otherwise).
    view = start_view_process(dict(os.environ), port=args.port, host=args.host) if args.view else None
    try:
        with stop_on_signals() as stop, cli_node("omniguide_bag_play") as node:
            counts = play_bag(node, args.bag, rate=args.rate,
                              clock_hz=args.clock_hz if args.clock else None, topics=args.topics,
                              loop=args.loop, delay_s=args.delay,
                              wait_for_subscribers_s=args.wait_for_subscribers or (VIEW_DISCOVERY_S if view else 0.0),
                              min_subscribers=args.min_subscribers,
                              running=lambda: not stop.is_set() and node.context.ok())
    finally:
        stop_view_process(view)
    for topic, count in sorted(counts.items()):
        print(f"{topic}: {count}")
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``bag record|info|recover|play`` on an argparse subparsers object."""
    bag = subparsers.add_parser("bag", help="record, inspect, recover and play rosbag2 bags")
    verbs = bag.add_subparsers(dest="bag_verb", required=True)

    p = verbs.add_parser("record", help="record topics of the live graph into a bag")
    p.add_argument("topics", nargs="*", help="topics to record")
    p.add_argument("-a", "--all", action="store_true", help="record every topic (re-polled every 0.5 s)")
    p.add_argument("-o", "--output", help="bag directory to create (default: rosbag2_<date>-<time>)")
    p.add_argument("-s", "--storage", choices=sorted(STORAGES), default="mcap")
    p.add_argument("--use-sim-time", action="store_true", help="stamp messages with /clock time")
    p.add_argument("-e", "--exclude", metavar="REGEX", help="with -a: skip topics matching REGEX")
    p.add_argument("--include-hidden", action="store_true", help="with -a: also hidden topics")
    p.add_argument("--qos-depth", type=int, default=DEFAULT_QOS_DEPTH)
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds")
    p.add_argument("--drain-quiet", type=non_negative_float, default=0.3, metavar="S",
                   help="after Ctrl-C, keep taking messages until none came for S seconds (0: stop at once)")
    p.add_argument("--progress", action="store_true",
                   help="publish /recorder/progress (the last /clock written, latched) for a lockstep "
                        "simulator's recorder_max_lag_s")
    p.add_argument("--ready-topics", nargs="+", default=[], metavar="TOPIC",
                   help="with --progress: announce readiness only once these have matched a publisher")
    p.add_argument("--diagnostics", action="store_true", help="publish the recorder's counts on /diagnostics")
    p.add_argument("--node-name", default="omniguide_bag_record")
    p.add_argument("--namespace", default="", metavar="NS",
                   help="a fleet robot's namespace (/robot_1): the recorder's node, progress and diagnostics "
                        "go there and it paces on NS/clock (what it records is what -a/-e or the topics say)")
    p.add_argument("--exact-node-name", action="store_true",
                   help="use --node-name as it is (default: with the pid appended)")
    p.add_argument("--shared-memory", action="store_true",
                   help="under localhost discovery, read on rmw_fastrtps's shared memory as the nodes do "
                        "(default: UDP on 127.0.0.1, so a stopped recorder cannot hold its writers up)")
    p.set_defaults(func=_cmd_record)

    p = verbs.add_parser("info", help="topics, types, counts and time span of a bag")
    p.add_argument("bag")
    p.add_argument("--no-recover", action="store_true",
                   help="do not rebuild a missing metadata.yaml (see 'bag recover')")
    p.set_defaults(func=_cmd_info)

    p = verbs.add_parser("recover", help="make a bag cut short by SIGKILL readable again")
    p.add_argument("bag")
    p.set_defaults(func=_cmd_recover)

    p = verbs.add_parser("play", help="publish a bag with its recorded timing")
    p.add_argument("bag")
    p.add_argument("-r", "--rate", type=positive_float, default=1.0)
    p.add_argument("--clock", action="store_true", help="publish /clock from the bag's times")
    p.add_argument("--clock-hz", type=positive_float, default=100.0,
                   help="/clock rate between messages (default 100)")
    p.add_argument("--topics", nargs="+", help="play only these topics")
    p.add_argument("-l", "--loop", action="store_true")
    p.add_argument("-d", "--delay", type=non_negative_float, default=0.0,
                   help="seconds to wait before the first message (discovery)")
    p.add_argument("--wait-for-subscribers", type=non_negative_float, default=0.0, metavar="S",
                   help="wait up to S seconds until every topic has --min-subscribers subscribers")
    p.add_argument("--min-subscribers", type=int, default=1, metavar="N")
    from ..view import add_view_arguments
    add_view_arguments(p, flag=True)
    p.set_defaults(func=_cmd_play)
    return bag


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (python -m omniguide_cli.bag ...), the same verbs as ./omniguide bag."""
    parser = argparse.ArgumentParser(prog="omniguide")
    add_parser(parser.add_subparsers(dest="verb", required=True))
    args = parser.parse_args(["bag", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args, []) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"omniguide bag: error: {exc}", file=sys.stderr)
        return 2

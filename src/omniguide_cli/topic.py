"""`topic list|echo|hz|info|pub`: what ros2cli's `ros2 topic` does, with rclpy only (no ros2cli wheels).

Types come from the graph; message classes from the type strings (graph_util.message_class).
echo prints the YAML layout of `ros2 topic echo` ('---' after each message); hz prints the
statistics of `ros2 topic hz` once a second, over the DDS reader's reception times (a busy CLI
process's late callbacks do not bunch them). pub fills a message from YAML
(message_fields.set_message_fields) and publishes it as `ros2 topic pub` does: at 1 Hz until
Ctrl-C, or --once / --times N after waiting for a matching subscription.
"""
from __future__ import annotations

import argparse
import array
import copy
import math
import sys
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import yaml
from rclpy.duration import Duration
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSPresetProfiles, QoSReliabilityPolicy

from .graph_names import NotFoundError, exits_1_when_not_found
from .graph_util import (
    GraphError,
    adapted_qos,
    cli_node,
    message_class,
    normalize_topic,
    positive_float,
    spin_until,
    stop_on_signals,
    topic_types,
    wait_for_graph,
)
from .message_fields import new_message, parse_yaml_mapping, set_message_fields

DEFAULT_TOPIC_TIMEOUT_S = 10.0
DEFAULT_SPIN_TIME_S = 1.0
HZ_WINDOW = 10000  # ros2 topic hz's default window
HZ_PRINT_PERIOD_S = 1.0
ECHO_QOS_DEPTH = 100
PUB_RATE_HZ = 1.0          # ros2 topic pub's default rate
PUB_KEEP_ALIVE_S = 0.1     # ros2 topic pub's --keep-alive: linger after the last message
PUB_ACK_TIMEOUT_S = 5.0    # and wait this long at most for reliable readers to acknowledge it
MATCH_POLL_S = 0.1         # ros2cli checks for matching subscriptions every 100 ms, says so every 1 s


# --------------------------------------------------------------------------------------------
# Messages as plain data
# --------------------------------------------------------------------------------------------

def is_message(value: Any) -> bool:
    return hasattr(type(value), "get_fields_and_field_types")


def message_to_plain(value: Any) -> Any:
    """A message as nested dicts / lists / scalars, fields in definition order."""
    if is_message(value):
        return {name: message_to_plain(getattr(value, name))
                for name in type(value).get_fields_and_field_types()}
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple, array.array)) or hasattr(value, "tolist"):
        items = value.tolist() if hasattr(value, "tolist") else list(value)
        return [message_to_plain(v) for v in items] if isinstance(items, list) else items
    return value


class _Dumper(yaml.SafeDumper):
    pass


def message_to_yaml(msg: Any) -> str:
    """YAML text of a message (or of one field), laid out as `ros2 topic echo` prints it."""
    plain = message_to_plain(msg)
    if not isinstance(plain, (dict, list)):
        return f"{plain}\n"  # a scalar field: ros2 prints the bare value
    return yaml.dump(plain, Dumper=_Dumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True, width=math.inf)


def flatten(plain: Any) -> list[Any]:
    """Leaf values depth first (the column order of `ros2 topic echo --csv`)."""
    if isinstance(plain, dict):
        return [leaf for v in plain.values() for leaf in flatten(v)]
    if isinstance(plain, list):
        return [leaf for v in plain for leaf in flatten(v)]
    return [plain]


def message_to_csv(msg: Any) -> str:
    return ",".join(str(v) for v in flatten(message_to_plain(msg)))


def select_field(msg: Any, path: str | None) -> Any:
    """msg.a.b for path 'a.b' (None: the message); GraphError naming the missing field."""
    if not path:
        return msg
    value = msg
    for i, name in enumerate(path.split(".")):
        if not is_message(value) or name not in type(value).get_fields_and_field_types():
            where = ".".join(path.split(".")[:i]) or type(msg).__name__
            raise GraphError(f"field '{name}' does not exist in {where}")
        value = getattr(value, name)
    return value


# --------------------------------------------------------------------------------------------
# Rates
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RateStats:
    """`ros2 topic hz` statistics of the intervals between consecutive receptions."""
    average_hz: float
    min_s: float
    max_s: float
    std_s: float
    window: int  # number of intervals

    def format(self) -> str:
        return (f"average rate: {self.average_hz:.3f}\n"
                f"\tmin: {self.min_s:.3f}s max: {self.max_s:.3f}s std dev: {self.std_s:.5f}s "
                f"window: {self.window}")


def rate_stats(times: list[float] | deque) -> RateStats | None:
    """Statistics of receive times (seconds, increasing); None with fewer than two."""
    if len(times) < 2:
        return None
    stamps = list(times)
    intervals = [b - a for a, b in zip(stamps, stamps[1:])]
    mean = sum(intervals) / len(intervals)
    if not mean > 0:
        return None
    variance = sum((d - mean) ** 2 for d in intervals) / len(intervals)
    return RateStats(1.0 / mean, min(intervals), max(intervals), math.sqrt(variance), len(intervals))


# --------------------------------------------------------------------------------------------
# Graph queries
# --------------------------------------------------------------------------------------------

def wait_for_publisher_type(node, topic: str, timeout_s: float,
                            stop: Callable[[], bool] = lambda: False) -> str:
    """The type of ``topic`` once it has a publisher (QoS is adapted to publishers)."""
    deadline = time.monotonic() + timeout_s
    while not stop():
        types = sorted({info.topic_type for info in node.get_publishers_info_by_topic(topic)})
        if len(types) > 1:
            raise GraphError(f"topic {topic} has publishers of several types: {', '.join(types)}")
        if types:
            return types[0]
        if time.monotonic() >= deadline:
            known = topic_types(node).get(topic)
            hint = f" (it exists, type {known[0]}, but nobody publishes)" if known else ""
            raise GraphError(f"no publisher on {topic} within {timeout_s:g} s{hint}")
        time.sleep(0.05)
    raise KeyboardInterrupt


def list_topics(node, settle_s: float = DEFAULT_SPIN_TIME_S) -> dict[str, list[str]]:
    return dict(sorted(wait_for_graph(node, settle_s).items()))


# --------------------------------------------------------------------------------------------
# Verbs
# --------------------------------------------------------------------------------------------

def _cmd_list(args: argparse.Namespace, extra: list[str]) -> int:
    with cli_node("omniguide_topic_list") as node:
        topics = list_topics(node, args.spin_time)
    for name, types in topics.items():
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


class _Echo:
    def __init__(self, args: argparse.Namespace, msg_class: type) -> None:
        self.args = args
        self.received = 0
        select_field(msg_class(), args.field)  # a wrong --field fails before any message

    def __call__(self, msg: Any) -> None:
        if self.args.count is not None and self.received >= self.args.count:
            return
        value = select_field(msg, self.args.field)
        if self.args.csv:
            print(message_to_csv(value), flush=True)
        else:
            sys.stdout.write(message_to_yaml(value) + "---\n")
            sys.stdout.flush()
        self.received += 1

    def done(self) -> bool:
        return self.args.count is not None and self.received >= self.args.count


def _cmd_echo(args: argparse.Namespace, extra: list[str]) -> int:
    if args.once:
        args.count = 1
    topic = normalize_topic(args.topic)
    with stop_on_signals() as stop, cli_node("omniguide_topic_echo") as node:
        msgtype = wait_for_publisher_type(node, topic, args.timeout, stop.is_set)
        cls = message_class(msgtype)
        echo = _Echo(args, cls)
        node.create_subscription(cls, topic, echo, adapted_qos(node, topic, ECHO_QOS_DEPTH))
        spin_until(node, lambda: stop.is_set() or echo.done())
    return 0


def reception_time_s(info: dict) -> float:
    """When the middleware received a message [s]: its MessageInfo's received_timestamp (the DDS
    reader's, system clock), taken before the message waits for this process's executor; the
    process's monotonic clock where the middleware gives none (0)."""
    stamp_ns = int(info.get("received_timestamp") or 0)
    return stamp_ns * 1e-9 if stamp_ns > 0 else time.monotonic()


def _cmd_hz(args: argparse.Namespace, extra: list[str]) -> int:
    topic = normalize_topic(args.topic)
    times: deque[float] = deque(maxlen=args.window + 1)
    received = 0

    def on_message(_: bytes, info: dict) -> None:
        nonlocal received
        times.append(reception_time_s(info))
        received += 1

    with stop_on_signals() as stop, cli_node("omniguide_topic_hz") as node:
        cls = message_class(wait_for_publisher_type(node, topic, args.timeout, stop.is_set))
        # Raw: nothing is deserialized, so the Python side keeps up with kHz topics.
        node.create_subscription(cls, topic, on_message, adapted_qos(node, topic), raw=True)
        start = time.monotonic()
        last_print = start
        printed_at = 0

        def tick() -> bool:
            nonlocal last_print, printed_at
            now = time.monotonic()
            if now - last_print >= HZ_PRINT_PERIOD_S:
                last_print = now
                stats = rate_stats(times)
                if stats is None or received == printed_at:
                    print("no new messages", flush=True)
                else:
                    print(stats.format(), flush=True)
                printed_at = received
            return stop.is_set() or (args.duration is not None and now - start >= args.duration)

        spin_until(node, tick)
    return 0


def _qos_lines(profile) -> list[str]:
    def name(policy) -> str:
        return getattr(policy, "name", str(policy))
    return [f"  Reliability: {name(profile.reliability)}",
            f"  History (Depth): {name(profile.history)} ({profile.depth})",
            f"  Durability: {name(profile.durability)}",
            f"  Lifespan: {profile.lifespan}",
            f"  Deadline: {profile.deadline}",
            f"  Liveliness: {name(profile.liveliness)}",
            f"  Liveliness lease duration: {profile.liveliness_lease_duration}"]


def _endpoint_lines(info) -> list[str]:
    return [f"Node name: {info.node_name}",
            f"Node namespace: {info.node_namespace}",
            f"Topic type: {info.topic_type}",
            f"Endpoint type: {getattr(info.endpoint_type, 'name', info.endpoint_type)}",
            f"GID: {'.'.join(f'{b:02x}' for b in info.endpoint_gid)}",
            "QoS profile:", *_qos_lines(info.qos_profile), ""]


UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"


def wait_for_endpoints(node, topic: str, timeout_s: float) -> None:
    """Until ``topic`` is in the graph and its endpoints' node names are known (they come from
    a separate discovery message, a little after the endpoints), or the timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if topic in topic_types(node):
            endpoints = [*node.get_publishers_info_by_topic(topic),
                         *node.get_subscriptions_info_by_topic(topic)]
            if all(e.node_name != UNKNOWN_NODE_NAME for e in endpoints):
                return
        time.sleep(0.05)


def topic_info_text(node, topic: str, verbose: bool) -> str:
    types = topic_types(node).get(topic)
    if not types:
        raise GraphError(f"unknown topic {topic}")
    publishers = node.get_publishers_info_by_topic(topic)
    subscriptions = node.get_subscriptions_info_by_topic(topic)
    lines = [f"Type: {', '.join(types)}", f"Publisher count: {len(publishers)}"]
    if verbose:
        lines.append("")
        for info in publishers:
            lines += _endpoint_lines(info)
    lines.append(f"Subscription count: {len(subscriptions)}")
    if verbose:
        lines.append("")
        for info in subscriptions:
            lines += _endpoint_lines(info)
    return "\n".join(lines).rstrip("\n")


def _cmd_info(args: argparse.Namespace, extra: list[str]) -> int:
    topic = normalize_topic(args.topic)
    with cli_node("omniguide_topic_info") as node:
        wait_for_endpoints(node, topic, args.timeout)
        # Discovery of one endpoint of a process comes with the others within a few tens of ms.
        time.sleep(args.settle)
        wait_for_endpoints(node, topic, args.timeout)
        print(topic_info_text(node, topic, args.verbose))
    return 0


def pub_qos(args: argparse.Namespace):
    """The publisher QoS of ros2 topic pub: a preset (default 'default') and its overrides."""
    profile = copy.copy(QoSPresetProfiles.get_from_short_key(args.qos_profile))  # the preset is shared
    if args.qos_history:
        profile.history = QoSHistoryPolicy.get_from_short_key(args.qos_history)
    if args.qos_reliability:
        profile.reliability = QoSReliabilityPolicy.get_from_short_key(args.qos_reliability)
    if args.qos_durability:
        profile.durability = QoSDurabilityPolicy.get_from_short_key(args.qos_durability)
    if args.qos_depth:
        profile.depth = args.qos_depth
    elif profile.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL and profile.depth == 0:
        profile.depth = 1
    return profile


def wait_for_subscriptions(publisher, count: int, max_wait_s: float | None, stop: Callable[[], bool]) -> None:
    """Until ``publisher`` matches ``count`` subscriptions; NotFoundError after ``max_wait_s``."""
    started = time.monotonic()
    polls = 0
    while publisher.get_subscription_count() < count:
        if polls % 10 == 0:
            print(f"Waiting for at least {count} matching subscription(s)...", flush=True)
        if max_wait_s is not None and time.monotonic() - started >= max_wait_s:
            raise NotFoundError(f"timed out waiting for subscribers: expected {count} but only got "
                                f"{publisher.get_subscription_count()} within {max_wait_s:g} s")
        if stop():
            raise KeyboardInterrupt
        polls += 1
        time.sleep(MATCH_POLL_S)


class _Publish:
    """One timer tick of ros2 topic pub: stamp the 'auto'/'now' fields, print, publish."""

    def __init__(self, node, publisher, msg: Any, stamp_setters: list, print_nth: int) -> None:
        self.node, self.publisher, self.msg = node, publisher, msg
        self.stamp_setters, self.print_nth = stamp_setters, print_nth
        self.count = 0

    def __call__(self) -> None:
        now = self.node.get_clock().now().to_msg()
        for set_stamp in self.stamp_setters:
            set_stamp(now)
        self.count += 1
        if self.print_nth and self.count % self.print_nth == 0:
            print(f"publishing #{self.count}: {self.msg!r}\n", flush=True)
        self.publisher.publish(self.msg)


@exits_1_when_not_found
def _cmd_pub(args: argparse.Namespace, extra: list[str]) -> int:
    topic = normalize_topic(args.topic)
    cls = message_class(args.message_type)
    msg = new_message(cls)
    stamp_setters = set_message_fields(msg, parse_yaml_mapping(args.values))
    times = 1 if args.once else args.times          # 0: until Ctrl-C
    wait_for = args.wait_matching_subscriptions
    if wait_for is None:
        wait_for = int(times != 0)                   # ros2cli: wait for one reader with --once/--times
    if wait_for == 0 and args.max_wait_time_secs is not None:
        raise GraphError("--max-wait-time-secs only works with --wait-matching-subscriptions, --once or --times")
    with stop_on_signals() as stop, cli_node("_omniguide_topic_pub") as node:
        publisher = node.create_publisher(cls, topic, pub_qos(args))
        wait_for_subscriptions(publisher, wait_for, args.max_wait_time_secs, stop.is_set)
        print("publisher: beginning loop", flush=True)
        publish = _Publish(node, publisher, msg, stamp_setters, args.print)
        publish()
        if times != 1:
            node.create_timer(1.0 / args.rate, publish)
            spin_until(node, lambda: stop.is_set() or (times != 0 and publish.count >= times))
        publisher.wait_for_all_acked(Duration(seconds=PUB_ACK_TIMEOUT_S))
        time.sleep(args.keep_alive)
    return 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def _nonnegative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _add_pub_parser(verbs) -> None:
    p = verbs.add_parser("pub", help="publish a message given in YAML (ros2 topic pub)")
    p.add_argument("topic", help="e.g. /goal_pose")
    p.add_argument("message_type", help="e.g. geometry_msgs/msg/PoseStamped")
    p.add_argument("values", nargs="?", default="{}",
                   help="the message in YAML, e.g. '{pose: {position: {x: 1.0}}}'; 'header: auto' and "
                        "'stamp: now' take the current time (default: all fields at defaults)")
    p.add_argument("-r", "--rate", type=positive_float, default=PUB_RATE_HZ, help="publishing rate [Hz] (default 1)")
    p.add_argument("-p", "--print", type=int, default=1, metavar="N",
                   help="print every N-th message published (default 1; 0: none)")
    once = p.add_mutually_exclusive_group()
    once.add_argument("-1", "--once", action="store_true", help="publish one message and exit")
    once.add_argument("-t", "--times", type=_nonnegative_int, default=0, help="publish this many messages and exit")
    p.add_argument("-w", "--wait-matching-subscriptions", type=_nonnegative_int, default=None, metavar="N",
                   help="wait for N matching subscriptions first (default 1 with --once/--times, else 0)")
    p.add_argument("--max-wait-time-secs", type=positive_float, default=None,
                   help="give up waiting for subscriptions after this long (default: wait for ever)")
    p.add_argument("--keep-alive", type=positive_float, default=PUB_KEEP_ALIVE_S, metavar="S",
                   help="stay this long after the last message (default 0.1)")
    p.add_argument("--qos-profile", choices=QoSPresetProfiles.short_keys(), default="default")
    p.add_argument("--qos-depth", type=_positive_int)
    p.add_argument("--qos-history", choices=QoSHistoryPolicy.short_keys())
    p.add_argument("--qos-reliability", choices=QoSReliabilityPolicy.short_keys())
    p.add_argument("--qos-durability", choices=QoSDurabilityPolicy.short_keys())
    p.set_defaults(func=_cmd_pub)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``topic list|echo|hz|info|pub`` on an argparse subparsers object."""
    topic = subparsers.add_parser("topic", help="inspect topics of the live graph")
    verbs = topic.add_subparsers(dest="topic_verb", required=True)

    p = verbs.add_parser("list", help="topics in the graph")
    p.add_argument("-t", "--show-types", action="store_true")
    p.add_argument("--spin-time", type=positive_float, default=DEFAULT_SPIN_TIME_S,
                   help="seconds of discovery before listing (default 1)")
    p.set_defaults(func=_cmd_list)

    p = verbs.add_parser("echo", help="print the messages of a topic")
    p.add_argument("topic")
    p.add_argument("--once", action="store_true", help="print one message and exit")
    p.add_argument("--count", type=_positive_int, help="print this many messages and exit")
    p.add_argument("--field", help="print only this field, e.g. pose.pose.position")
    p.add_argument("--csv", action="store_true", help="one comma-separated line per message")
    p.add_argument("--timeout", type=positive_float, default=DEFAULT_TOPIC_TIMEOUT_S,
                   help="seconds to wait for a publisher (default 10)")
    p.set_defaults(func=_cmd_echo)

    p = verbs.add_parser("hz", help="receive rate of a topic (from the DDS reception times)")
    p.add_argument("topic")
    p.add_argument("-w", "--window", type=_positive_int, default=HZ_WINDOW)
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds")
    p.add_argument("--timeout", type=positive_float, default=DEFAULT_TOPIC_TIMEOUT_S)
    p.set_defaults(func=_cmd_hz)

    p = verbs.add_parser("info", help="type, publisher and subscription counts of a topic")
    p.add_argument("topic")
    p.add_argument("-v", "--verbose", action="store_true", help="list the endpoints and their QoS")
    p.add_argument("--timeout", type=positive_float, default=5.0,
                   help="seconds to wait for the topic to appear (default 5)")
    p.add_argument("--settle", type=float, default=0.3, help=argparse.SUPPRESS)
    p.set_defaults(func=_cmd_info)

    _add_pub_parser(verbs)
    return topic


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (python -m omniguide_cli.topic ...), the same verbs as ./omniguide topic."""
    parser = argparse.ArgumentParser(prog="omniguide")
    add_parser(parser.add_subparsers(dest="verb", required=True))
    args = parser.parse_args(["topic", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args, []) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"omniguide topic: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""Recording: the live graph's CDR bytes into a rosbag2 bag."""
from __future__ import annotations

import threading
from pathlib import Path
from typing import Callable

from rclpy.clock import Clock as RclpyClock
from rclpy.clock import ClockType
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

from ..graph_util import DEFAULT_QOS_DEPTH, GraphError, adapted_qos, message_class, normalize_topic
from .common import (
    BAG_VERSION,
    CHECKPOINT_PERIOD_S,
    INFINITE_QOS_TIME,
    NS_PER_S,
    POLL_PERIOD_S,
    STORAGES,
    BagError,
    typestore,
)
from .loss import TopicLoss, leading_stamp_ns

RECORDING_FILE = "recording.json"   # beside metadata.yaml: what was written and lost, per topic
PROGRESS_TOPIC = "/recorder/progress"
PROGRESS_SOURCE = "/clock"
# Progress goes out on this timer (when it moved): at 10x real time 20 ms are 0.2 s of simulated
# time, so the simulator's recorder_max_lag_s must be larger than that (the orchestrator's 0.5 s).
PROGRESS_TIMER_S = 0.02
# The recorder sees its own side of a match only; the publisher's side (it must have the
# recorder's reader before it sends, the topics being volatile) completes in the publisher's
# process a moment later. Without this margin a loaded machine lost a run's first 14 periods.
MATCH_MARGIN_S = 0.5
DIAGNOSTICS_PERIOD_S = 1.0
# Periodic traffic that never goes quiet: writing it is not activity (see _progress_tick).
HOUSEKEEPING_TOPICS = frozenset({"/diagnostics", "/rosout", "/parameter_events", PROGRESS_TOPIC})

def _qos_time(duration) -> QosTime:
    ns = duration.nanoseconds
    if ns >= 2**63 - 1:
        return INFINITE_QOS_TIME
    return QosTime(ns // NS_PER_S, ns % NS_PER_S)


def offered_qos(profile) -> Qos:
    """An rclpy QoSProfile (as the graph reports a publisher's) as rosbags' Qos record.

    rclpy's and rosbags' policy enums share rmw's numbering, so the values carry over.
    """
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_qos_time(profile.deadline),
        lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def is_hidden_topic(topic: str) -> bool:
    """ROS hides names with a component starting with '_' (action and service internals)."""
    return any(part.startswith("_") for part in topic.split("/"))


def checkpoint(writer: Writer) -> None:
    """Push what rosbags holds in memory to the file, so a SIGKILL loses only what came after.

    MCAP: close the chunk being filled (rosbags keeps it in memory until 1 MiB) and flush.
    sqlite3: commit the open transaction (rosbags commits only at close).
    """
    storage = writer.storage
    if isinstance(storage, McapWriter):
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
    elif isinstance(storage, Sqlite3Writer):
        storage.conn.commit()


class BagRecorder:
    """Records topics of the live graph into a rosbag2 bag (mcap or sqlite3).

    The caller spins ``node``; the recorder adds two steady-clock timers to it: one re-polls
    the graph every ``poll_period_s`` (topics that appear later are recorded from then on, once
    they have a publisher, with a QoS matching the publishers: latched topics arrive), one
    checkpoints the bag every CHECKPOINT_PERIOD_S. ``topics=None`` records every topic (hidden
    ones only with ``include_hidden``; ``exclude(topic) -> True`` skips one). Each message is
    written with the time of ``clock`` when its callback runs: by default the node's clock, so
    sim time when the node has use_sim_time, wall time otherwise; pass another rclpy Clock to
    choose. Callbacks may run on several threads: writes are serialized by a lock. ``stop()``
    finalizes the bag and writes RECORDING_FILE beside it.

    Nothing is lost silently: subscriptions are KEEP_ALL where the publishers are reliable, and
    every sample's DDS sequence number is checked (``loss``), so ``lost()`` tells per topic what
    never arrived. With ``progress=True`` the recorder paces a lockstep run: once every topic of
    ``ready_topics`` has matched its publisher (plus MATCH_MARGIN_S) it publishes, latched on
    PROGRESS_TOPIC (rosgraph_msgs/Clock), the stamp of the last /clock it has written, and the
    simulator holds a period while that is more than its ``recorder_max_lag_s`` behind. /clock
    stands for the whole period: the executor takes one sample of every ready topic per turn, so
    no topic's backlog runs far beyond the clock's. The progress is re-sent on its timer while
    anything but housekeeping is being written, so its silence tells a run's end was recorded. ``diagnostics=True`` publishes the counts on
    /diagnostics (recorded with the rest).
    """

    def __init__(self, node, out_dir: str | Path, topics: list[str] | None = None,
                 storage: str = "mcap", *, clock=None, exclude: Callable[[str], bool] | None = None,
                 include_hidden: bool = False, qos_depth: int = DEFAULT_QOS_DEPTH,
                 poll_period_s: float = POLL_PERIOD_S, keep_all: bool = True, progress: bool = False,
                 ready_topics: list[str] | None = None, diagnostics: bool = False) -> None:
        if storage not in STORAGES:
            raise BagError(f"storage must be one of {', '.join(STORAGES)}, got '{storage}'")
        if qos_depth < 1:
            raise BagError(f"qos_depth must be >= 1, got {qos_depth}")
        self.path = Path(out_dir)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; a bag is never overwritten")
        self.storage = storage
        self._node = node
        self._clock = clock if clock is not None else node.get_clock()
        self._wanted = None if topics is None else {normalize_topic(t) for t in topics}
        self._exclude = exclude
        self._include_hidden = include_hidden
        self._qos_depth = qos_depth
        self._keep_all = keep_all
        self._lock = threading.Lock()
        self._loss: dict[str, TopicLoss] = {}
        self._publishers: dict[str, int] = {}
        self._ready_topics = [normalize_topic(t) for t in (ready_topics or [])]
        self._ready_since: float | None = None
        self.ready = False
        self._progress_ns = 0
        self._progress_sent: int | None = None
        self._progress_pub = None
        self._active = False
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._connections: dict[str, object] = {}
        self._types: dict[str, str] = {}
        self._subscriptions: dict[str, object] = {}
        self._counts: dict[str, int] = {}
        self._skipped: dict[str, str] = {}
        self._held: list[tuple[object, str, bytes]] = []
        self._closed = False
        self._timers: list = []
        # As the node resolves them: a fleet robot's recorder (namespace /robot_1, /clock remapped
        # to /robot_1/clock) paces on its own robot's clock and publishes its progress there.
        self._progress_source = node.resolve_topic_name(PROGRESS_SOURCE)
        self._housekeeping = frozenset({"/rosout", "/parameter_events"}) | {
            node.resolve_topic_name(name.lstrip("/")) for name in HOUSEKEEPING_TOPICS - {"/rosout", "/parameter_events"}}
        self.poll()
        # Steady clock: with sim time, node-clock timers would stall until the first /clock.
        steady = RclpyClock(clock_type=ClockType.STEADY_TIME)
        self._timers = [node.create_timer(poll_period_s, self.poll, clock=steady),
                        node.create_timer(CHECKPOINT_PERIOD_S, self._checkpoint, clock=steady)]
        if progress:
            from rosgraph_msgs.msg import Clock

            from omniguide_ros.qos import LATCHED
            self._clock_msg = Clock
            self._progress_pub = node.create_publisher(Clock, PROGRESS_TOPIC.lstrip("/"), LATCHED)
            self._timers.append(node.create_timer(PROGRESS_TIMER_S, self._progress_tick, clock=steady))
        else:
            self.ready = True
        if diagnostics:
            from diagnostic_msgs.msg import DiagnosticArray
            self._diag_pub = node.create_publisher(DiagnosticArray, "diagnostics", 10)
            self._timers.append(node.create_timer(DIAGNOSTICS_PERIOD_S, self.publish_diagnostics, clock=steady))

    # -- what is being recorded ---------------------------------------------------------------
    @property
    def recording(self) -> dict[str, str]:
        """topic -> type of every topic subscribed so far."""
        return dict(self._types)

    @property
    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    @property
    def skipped(self) -> dict[str, str]:
        """topic -> why it is not recorded (non-standard type, several types on one topic)."""
        return dict(self._skipped)

    @property
    def missing(self) -> list[str]:
        """Requested topics that have not shown up in the graph (with a publisher) yet."""
        if self._wanted is None:
            return []
        return sorted(self._wanted - set(self._types) - set(self._skipped))

    def matched(self) -> set[str]:
        """Topics whose subscription has matched at least one publisher. A subscription exists as
        soon as discovery names the topic, but until it has matched, the publisher's messages
        (volatile durability) are not delivered to it: a run started in between loses its first
        periods from the bag."""
        return {t for t, sub in list(self._subscriptions.items()) if sub.get_publisher_count() > 0}

    # -- discovery ----------------------------------------------------------------------------
    def _wants(self, topic: str) -> bool:
        if self._wanted is not None:
            return topic in self._wanted
        if not self._include_hidden and is_hidden_topic(topic):
            return False
        return not (self._exclude is not None and self._exclude(topic))

    def poll(self) -> list[str]:
        """Subscribe to topics that appeared since the last poll; returns their names."""
        added = []
        for topic, types in self._node.get_topic_names_and_types():
            if topic in self._types:
                self._publishers[topic] = max(self._publishers.get(topic, 0), self._node.count_publishers(topic))
                continue
            if topic in self._skipped or not self._wants(topic):
                continue
            # Wait for a publisher: the subscription's QoS is adapted to what publishers offer.
            publishers = self._node.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            if len(types) != 1:
                self._skipped[topic] = f"several types on one topic: {', '.join(types)}"
                continue
            if self._subscribe(topic, types[0], publishers):
                added.append(topic)
        return added

    def _subscribe(self, topic: str, msgtype: str, publishers) -> bool:
        if msgtype not in typestore().types:
            self._skipped[topic] = f"{msgtype} is not a standard interface (not in the typestore)"
            return False
        try:
            cls = message_class(msgtype)
        except GraphError as exc:
            self._skipped[topic] = str(exc)
            return False
        qos = adapted_qos(self._node, topic, self._qos_depth, keep_all=self._keep_all)
        with self._lock:
            if self._closed:
                return False
            connection = self._writer.add_connection(
                topic, msgtype, typestore=typestore(),
                offered_qos_profiles=[offered_qos(p.qos_profile) for p in publishers])
            self._connections[topic] = connection
            self._types[topic] = msgtype
            self._counts[topic] = 0
            self._loss[topic] = TopicLoss()
            self._publishers[topic] = len(publishers)
        self._subscriptions[topic] = self._node.create_subscription(
            cls, topic, lambda data, info, c=connection, t=topic: self._on_message(c, t, data, info), qos,
            raw=True)
        return True

    # -- writing ------------------------------------------------------------------------------
    def _on_message(self, connection, topic: str, data: bytes, info: dict | None = None) -> None:
        with self._lock:
            if self._closed:
                return
            if info is not None:
                self._loss[topic].note(info.get("publication_sequence_number"))
            if topic == self._progress_source and self._progress_pub is not None:
                self._progress_ns = max(self._progress_ns, leading_stamp_ns(data) or 0)
            if topic not in self._housekeeping:
                self._active = True
            stamp = self._clock.now().nanoseconds
            if stamp == 0:
                # Sim time before the first /clock: hold the message, stamp it with the first
                # non-zero time (dropping it would lose data, stamping it 0 would stretch the bag).
                self._held.append((connection, topic, data))
                return
            self._write_held(stamp)
            self._write(connection, topic, stamp, data)

    def _write(self, connection, topic: str, stamp: int, data: bytes) -> None:
        self._writer.write(connection, stamp, data)
        self._counts[topic] += 1

    def _write_held(self, stamp: int) -> None:
        for connection, topic, data in self._held:
            self._write(connection, topic, stamp, data)
        self._held.clear()

    # -- pacing -------------------------------------------------------------------------------
    def _progress_tick(self) -> None:
        if not self.ready:
            self._check_ready()
            return
        self._send_progress()

    def _check_ready(self) -> None:
        """Ready once every ready topic has matched a publisher, MATCH_MARGIN_S ago."""
        import time
        if set(self._ready_topics) - self.matched():
            self._ready_since = None
            return
        now = time.monotonic()
        if self._ready_since is None:
            self._ready_since = now
        if now - self._ready_since >= MATCH_MARGIN_S:
            self.ready = True
            self._send_progress(force=True)

    def _send_progress(self, force: bool = False) -> None:
        progress, active, self._active = self._progress_ns, self._active, False
        if not force and not active and progress == self._progress_sent:
            return
        self._progress_sent = progress
        msg = self._clock_msg()
        msg.clock.sec, msg.clock.nanosec = divmod(progress, NS_PER_S)
        self._progress_pub.publish(msg)

    # -- what was lost ------------------------------------------------------------------------
    def lost(self) -> dict[str, int | None]:
        """topic -> messages that never arrived (None: unknowable, several publishers)."""
        return {t: s["lost"] for t, s in self.stats().items()}

    def stats(self) -> dict[str, dict]:
        with self._lock:
            return {t: self._loss[t].summary(self._counts[t], self._publishers.get(t, 0)) for t in self._loss}

    def publish_diagnostics(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        stats = self.stats()
        lost = {t: s["lost"] for t, s in stats.items() if s["lost"]}
        status = DiagnosticStatus(name="omniguide_bag: recorder", hardware_id=str(self.path),
                                  level=DiagnosticStatus.WARN if lost else DiagnosticStatus.OK,
                                  message=f"lost {sum(lost.values())} messages on {', '.join(sorted(lost))}"
                                  if lost else "no message lost")
        values = {"messages": sum(s["messages"] for s in stats.values()), "topics": len(stats),
                  "lost_messages": sum(lost.values()), "progress_s": self._progress_ns / NS_PER_S}
        values.update({f"lost {t}": n for t, n in sorted(lost.items())})
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._clock.now().to_msg()
        self._diag_pub.publish(msg)

    def _checkpoint(self) -> None:
        with self._lock:
            if not self._closed:
                checkpoint(self._writer)

    def stop(self) -> dict[str, int]:
        """Finalize the bag (index, summary, metadata.yaml); idempotent. Returns counts per topic."""
        with self._lock:
            already = self._closed
            if not self._closed:
                self._closed = True
                self._write_held(0)
                self._writer.close()
        if not already:
            self._write_recording_file()
        self._release_ros_handles()
        return self.counts

    def _write_recording_file(self) -> None:
        import json
        stats = self.stats()
        known = [s["lost"] for s in stats.values() if s["lost"] is not None]
        summary = {"topics": stats, "lost_messages": sum(known),
                   "uncounted_topics": sorted(t for t, s in stats.items() if s["lost"] is None)}
        (self.path / RECORDING_FILE).write_text(json.dumps(summary, indent=2, sort_keys=True))

    def _release_ros_handles(self) -> None:
        # After a signal the context is already shut down and destroy_* may raise: the bag is
        # finalized by then, so these are best effort.
        handles = [(self._node.destroy_timer, t) for t in self._timers]
        if self._progress_pub is not None:
            handles.append((self._node.destroy_publisher, self._progress_pub))
        handles += [(self._node.destroy_subscription, s) for s in self._subscriptions.values()]
        for destroy, handle in handles:
            try:
                destroy(handle)
            except Exception:
                pass
        self._subscriptions.clear()

    def __enter__(self) -> "BagRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


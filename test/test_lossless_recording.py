"""Nothing lost under load (issue 12): a busy machine slows a lockstep run down, it does not thin
its bag or change what the run reports; in realtime, what the recorder cannot keep is counted.

The unit part checks the loss accounting (DDS sequence numbers) and the stamp reading without ROS.
The graph part runs experiment_line on dead reckoning (20 s, the 24 V catch-up included) three
ways: unloaded, beside three busy loops on the two cores, and with the recorder SIGSTOPped in the
middle until the loop has stood still for 2 s (however slowly a busy machine ran it before), and
asks each bag for every period of every loop topic and the same metrics; then a realtime run whose
recorder is stopped longer than the publishers' 1000-sample histories last.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import graph_helpers as gh  # noqa: E402

from omniguide_cli.bag.loss import TopicLoss, leading_stamp_ns  # noqa: E402

LOOP_TOPICS = ["/clock", "/sim/wheel_states", "/sim/ground_truth", "/sim/motor_voltage", "/wheel_states",
               "/odom", "/wheel_cmd", "/controller/state", "/controller/reference"]
RUN = ("controller.feedback=odom", "duration_s=20")
RUN_TIMEOUT_S = 900.0          # a busy 2-core machine runs this at a fraction of real time
BUSY_LOOPS = 3
HELD_WITNESS_S = 2.0          # the recorder stays stopped until /clock stood still this long
HOLD_TIMEOUT_S = 300.0
SIGSTOP_AFTER_BYTES = 600_000  # about a third of the run's MCAP file: mid-run


# -- the accounting, without ROS ---------------------------------------------------------------

def test_sequence_gaps_count_exactly_what_never_arrived():
    loss = TopicLoss()
    for seq in [1, 2, 3, 7, 8, 20]:           # 4-6 and 9-19 missing: 3 + 11
        loss.note(seq)
    assert loss.lost == 14 and loss.first_sequence == 1 and loss.writers == 1
    for seq in [1, 2, 5]:                     # a restarted publisher counts again from 1
        loss.note(seq)
    assert loss.lost == 16 and loss.writers == 2
    assert loss.summary(messages=9, max_publishers=1)["lost"] == 16
    assert loss.summary(messages=9, max_publishers=2)["lost"] is None   # interleaved: unknowable
    unnumbered = TopicLoss()
    unnumbered.note(None)
    assert unnumbered.summary(1, 1)["lost"] is None


def test_leading_stamp_reads_header_and_clock_cdr():
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    Time = store.types["builtin_interfaces/msg/Time"]
    clock = store.types["rosgraph_msgs/msg/Clock"](clock=Time(sec=12, nanosec=345_000_000))
    assert leading_stamp_ns(bytes(store.serialize_cdr(clock, "rosgraph_msgs/msg/Clock"))) == 12_345_000_000
    Header = store.types["std_msgs/msg/Header"]
    joints = store.types["sensor_msgs/msg/JointState"](
        header=Header(stamp=Time(sec=3, nanosec=7), frame_id="base_link"), name=["a"],
        position=np.array([1.0]), velocity=np.array([], float), effort=np.array([], float))
    data = bytes(store.serialize_cdr(joints, "sensor_msgs/msg/JointState"))
    assert leading_stamp_ns(data) == 3_000_000_007
    big_endian = bytes(store.serialize_cdr(joints, "sensor_msgs/msg/JointState", little_endian=False))
    assert leading_stamp_ns(big_endian) == 3_000_000_007
    assert leading_stamp_ns(b"\x00\x01\x00\x00") is None


# -- the graph ------------------------------------------------------------------------------------

def _recorder_pid(bag_dir: Path) -> int | None:
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"omniguide_cli.bag" in cmdline and str(bag_dir).encode() in cmdline:
            return int(entry.name)
    return None


def _stop_recorder_mid_run(bag_dir: Path, seconds: float, after_bytes: int, done: dict) -> None:
    """SIGSTOP the run's recorder for ``seconds`` once its bag has grown past ``after_bytes``."""
    _stop_recorder_until(bag_dir, after_bytes, done, lambda: time.sleep(seconds))


def _stop_recorder_until(bag_dir: Path, after_bytes: int, done: dict, stopped_while: Callable[[], None]) -> None:
    """SIGSTOP the run's recorder once its bag has grown past ``after_bytes``; SIGCONT it when
    ``stopped_while()`` returns."""
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while time.monotonic() < deadline:
        mcap = bag_dir / "bag.mcap"
        pid = _recorder_pid(bag_dir)
        if pid and mcap.exists() and mcap.stat().st_size >= after_bytes:
            os.kill(pid, signal.SIGSTOP)
            try:
                stopped_while()
            finally:
                os.kill(pid, signal.SIGCONT)
            done["stopped_at_bytes"] = mcap.stat().st_size
            return
        time.sleep(0.05)


class ClockWatch:
    """The latest /clock a probe saw and since when (wall) it has not changed; started before the
    run, so nothing depends on discovery while the recorder is stopped."""

    def __init__(self, probe: gh.Probe) -> None:
        from rosgraph_msgs.msg import Clock
        self.latest: float | None = None
        self.since = time.monotonic()
        probe.on("/clock", Clock, self._on_clock)

    def _on_clock(self, msg) -> None:
        t = msg.clock.sec + msg.clock.nanosec * 1e-9
        if t != self.latest:
            self.latest, self.since = t, time.monotonic()

    def until_the_loop_stands(self, done: dict) -> Callable[[], None]:
        """While the recorder is stopped: wait until /clock has stood still for HELD_WITNESS_S of
        wall time (the simulator holding), however slowly the busy machine ran the loop before."""
        def watch() -> None:
            done["clock_at_stop_s"] = self.latest
            gh.wait_for(lambda: time.monotonic() - self.since >= HELD_WITNESS_S, HOLD_TIMEOUT_S,
                        f"/clock standing still for {HELD_WITNESS_S} s")
            done["clock_at_release_s"] = self.latest
        return watch


def _busy_loops(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def _distinct_stamps(bag_dir: Path) -> dict[str, int]:
    from omniguide_cli.bag import read_messages
    topics = read_messages(bag_dir, LOOP_TOPICS)
    return {t: len({(gh.stamp_s(m) if t != "/clock" else m.clock.sec + m.clock.nanosec * 1e-9)
                    for _, m in topics.get(t, [])}) for t in LOOP_TOPICS}


@pytest.fixture(scope="module")
def runs(graph_domain, tmp_path_factory):
    """The same lockstep run unloaded, beside busy loops, and with its recorder SIGSTOPped."""
    root = tmp_path_factory.mktemp("lossless")
    results = {"unloaded": gh.run_graph("experiment_line", root / "unloaded", RUN, timeout_s=RUN_TIMEOUT_S)}
    hogs = _busy_loops(BUSY_LOOPS)
    try:
        results["busy"] = gh.run_graph("experiment_line", root / "busy", RUN, timeout_s=RUN_TIMEOUT_S)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    stopped: dict = {}
    with gh.Probe(graph_domain, "lossless_clock_watch") as probe:
        clock = ClockWatch(probe)
        stopper = threading.Thread(target=_stop_recorder_until, daemon=True,
                                   args=(root / "stopped" / "bag", SIGSTOP_AFTER_BYTES, stopped,
                                         clock.until_the_loop_stands(stopped)))
        stopper.start()
        results["stopped"] = gh.run_graph("experiment_line", root / "stopped", RUN, timeout_s=RUN_TIMEOUT_S)
        stopper.join(timeout=5.0)
    results["stopped"]["_sigstop"] = stopped
    return root, results


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("run", ["unloaded", "busy", "stopped"])
def test_every_period_of_every_loop_topic_is_in_the_bag(runs, run):
    root, results = runs
    metrics = results[run]
    periods = metrics["control"]["simulator_periods"]
    assert periods == 2000                                   # 20 s at 100 Hz, stepped by the simulator
    assert metrics["bag"]["lost_messages"] == 0 and metrics["bag"]["lost_by_topic"] == {}
    stamps = _distinct_stamps(root / run / "bag")
    print(f"[lossless] {run}: distinct stamps per loop topic {stamps}")
    assert stamps == {t: periods + 1 for t in LOOP_TOPICS}   # period 0 .. 2000, each once
    assert metrics["control"]["missed_periods"] == 0 and metrics["control"]["recorded_gap_periods"] == 0
    assert "warnings" not in metrics


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("run", ["busy", "stopped"])
def test_load_and_a_stalled_recorder_change_no_metric(runs, run):
    _, results = runs
    unloaded, loaded = results["unloaded"], results[run]
    for section in ("tracking", "localization"):
        assert loaded[section] == unloaded[section], section      # bit for bit: lockstep odom
    same_control = {k: v for k, v in unloaded["control"].items()}
    assert {k: loaded["control"][k] for k in same_control} == same_control


@pytest.mark.ros
@pytest.mark.slow
def test_the_stalled_recorder_held_the_loop_instead_of_losing(runs):
    """Stopped, the recorder lets the loop run on at most RECORDER_MAX_LAG_S (plus a period) past
    what it had written, then the simulator holds, for as long as the stop lasts."""
    from omniguide_cli.run_params import RECORDER_MAX_LAG_S
    root, results = runs
    stop = results["stopped"]["_sigstop"]
    assert stop.get("stopped_at_bytes", 0) >= SIGSTOP_AFTER_BYTES
    ran_on_s = stop["clock_at_release_s"] - stop["clock_at_stop_s"]
    simulator = gh.bag_diagnostics(root / "stopped", "omniguide_sim: simulator")
    held_s = float(simulator["recorder_held_s"])
    print(f"[lossless] recorder stopped at /clock {stop['clock_at_stop_s']:.2f} s, loop ran on {ran_on_s:.2f} s; "
          f"simulator held {simulator['recorder_holds']} times, {held_s} s")
    assert 0.0 <= ran_on_s <= RECORDER_MAX_LAG_S + 0.05   # + what the probe's /clock lagged
    assert int(simulator["recorder_holds"]) >= 1
    assert held_s >= HELD_WITNESS_S * 0.9   # the hold the watcher saw (and any other)


REALTIME_RUN = ("controller.feedback=odom", "duration_s=20")
REALTIME_SIGSTOP_S = 14.0      # 1400 periods: more than a publisher's 1000-sample history


@pytest.mark.ros
@pytest.mark.slow
def test_realtime_losses_are_counted_and_reported(graph_domain, tmp_path):
    """Realtime cannot wait for the recorder: stopped for 14 s it loses the oldest samples of every
    loop topic; the bag then says so, exactly (recorded + lost = published), and so do the metrics."""
    from omniguide_cli import orchestrate
    out = tmp_path / "realtime"
    stopped: dict = {}
    stopper = threading.Thread(target=_stop_recorder_mid_run,
                               args=(out / "bag", REALTIME_SIGSTOP_S, 200_000, stopped), daemon=True)
    stopper.start()
    with gh.wall_clock_bound(RUN_TIMEOUT_S, "realtime run"):
        metrics, _ = orchestrate.run_graph_scenario("experiment_line", out, list(REALTIME_RUN), mode="realtime")
    stopper.join(timeout=5.0)
    assert stopped.get("stopped_at_bytes")
    recording = json.loads((out / "bag" / "recording.json").read_text())
    published = metrics["control"]["simulator_periods"] + 1
    clock = recording["topics"]["/clock"]
    print(f"[lossless] realtime, recorder stopped {REALTIME_SIGSTOP_S} s: /clock {clock}, "
          f"lost {recording['lost_messages']} in all")
    assert clock["lost"] > 0 and clock["messages"] + clock["lost"] == published
    assert metrics["bag"]["lost_messages"] == recording["lost_messages"] > 0
    assert metrics["bag"]["lost_by_topic"]["/clock"] == clock["lost"]
    assert metrics["control"]["achieved_rate_hz"] is None
    assert any("lost" in w for w in metrics["warnings"])
    recorder_log = (out / "logs" / "recorder.log").read_text()
    assert f"LOST {clock['lost']} messages of /clock" in recorder_log

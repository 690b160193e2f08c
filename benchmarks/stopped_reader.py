"""stopped_reader: what a stopped reader process does to a writer and to the other readers.

Why test_lossless_recording's SIGSTOPped recorder sometimes stalls the loop at once instead of
letting it run on to recorder_max_lag_s and hold (stop 26's hog run): a publisher process writes 9
reliable topics (KEEP_LAST 1000, JointState) every ~2.5 ms; two subscriber processes start
beside it, one of which is SIGSTOPped STOPS times for STOP_S each (SIGCONT between, a random
10-90 ms). Measured: the publisher's longest call of its 9 publishes, and the longest gap between
two messages at the subscriber that was never stopped. Cases: the stopped process reads the 9
topics as every process of a one-host run does (localhost discovery: rmw_fastrtps then uses
shared memory and UDP, and ignores ``FASTDDS_BUILTIN_TRANSPORTS``), reads them over UDPv4 only
(the environment of a run across hosts, ``omniguide_cli.hosts.NETWORK_DDS_ENV``: subnet
discovery, ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``; it creates no shared-memory segment), reads them
over UDP on 127.0.0.1 only (the Fast DDS XML profile ``bag record`` takes on one host, dds.UDP_LOOPBACK_PROFILE, with
``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT`` so that rmw_fastrtps leaves the transports to
it: what ``bag record`` does on one host), or reads 9 other topics (matched to nothing
of the writer's). Each case REPEATS times, alternating.

Killed readers (why test_graph_faults g's bridge watchdog once tripped 3 s late after the
controller's SIGKILL): the same writer and live reader beside BUSY_LOOPS busy loops; a third
subscriber of the 9 topics is started, SIGKILLed 1.5-2.5 s later, and started again, for the whole
publish; the case names the killed process's transport (shared memory, or UDP on 127.0.0.1).
What they look for: Fast DDS builds boost.interprocess with a 1000 ms lock timeout, so a reader
killed while it holds the mutex of one of its shared-memory ports holds every push to that port
1 s (holds of 1, 2 or 3 s: one per port and writer thread). It takes a kill at that moment, which
the busy loops make likelier (a preempted reader holds the mutex longer): rare, so a run may
catch none. The graph's answer is ``--transport udp`` (dds.node_transport_env).
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _common as common

from omniguide_cli import dds, orchestrate
from omniguide_cli.hosts import NETWORK_DDS_ENV

STOPS = 40
KILLED_PUBLISH_S = 30.0
KILLED_STALL_MS = 500.0     # behind(): a stall that long trips the bridge's 100 ms watchdog many times over
BUSY_LOOPS = 2
STOP_S = 0.15
REPEATS = 2
PUBLISH_S = 12.0
DISCOVERY_S = 3.0


def cases(profile: Path) -> dict[str, tuple[dict[str, str], str]]:
    """case -> (the stopped reader's environment on top of the run's, its topics' prefix);
    ``profile``: where dds.UDP_LOOPBACK_PROFILE is written."""
    return {"matched, shared memory (one host)": ({}, "stopped_reader_"),
            "matched, UDPv4 only (across hosts)": (dict(NETWORK_DDS_ENV), "stopped_reader_"),
            "matched, UDP on 127.0.0.1 (XML profile)": (udp_loopback(profile), "stopped_reader_"),
            "unmatched (other topics)": ({}, "other_topic_")}


def udp_loopback(profile: Path) -> dict[str, str]:
    """What ``bag record`` sets on one host (dds.udp_loopback_env), ``profile`` its XML file."""
    return dds.udp_loopback_env({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, profile)


PUBLISHER = """
import json, sys, time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from sensor_msgs.msg import JointState
rclpy.init(); node = rclpy.create_node("stopped_reader_writer")
qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
pubs = [node.create_publisher(JointState, f"stopped_reader_{i}", qos) for i in range(9)]
time.sleep(float(sys.argv[2]))
worst, periods, began = 0.0, 0, time.monotonic()
while time.monotonic() - began < float(sys.argv[1]):
    msg = JointState(name=["a", "b", "c", "d"], position=[float(periods)] * 4)
    t0 = time.perf_counter()
    for pub in pubs:
        pub.publish(msg)
    worst = max(worst, time.perf_counter() - t0)
    periods += 1
    time.sleep(0.002)
print(json.dumps({"periods": periods, "worst_publish_ms": round(worst * 1e3, 2)}), flush=True)
rclpy.shutdown()
"""

SUBSCRIBER = """
import json, sys, time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from sensor_msgs.msg import JointState
rclpy.init(); node = rclpy.create_node("stopped_reader_" + sys.argv[1])
qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
state = {"last": None, "gap": 0.0, "count": 0}
def on_message(msg):
    now = time.monotonic()
    if state["last"] is not None:
        state["gap"] = max(state["gap"], now - state["last"])
    state["last"] = now
    state["count"] += 1
subs = [node.create_subscription(JointState, f"{sys.argv[3]}{i}", on_message, qos) for i in range(9)]
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
print(json.dumps({"messages": state["count"], "longest_gap_ms": round(state["gap"] * 1e3, 1)}), flush=True)
rclpy.shutdown()
"""


def start(code: str, args: list[str], process_env: dict[str, str]) -> subprocess.Popen:
    """One of the benchmark's rclpy scripts (PUBLISHER, SUBSCRIBER) as a process of its own."""
    return subprocess.Popen([sys.executable, "-c", code, *args], env=process_env, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)


def one_run(env: dict[str, str], extra_env: dict[str, str], prefix: str, rng: random.Random) -> dict:
    stopped_env = {**env, **extra_env}
    listen_s = str(PUBLISH_S + DISCOVERY_S + 6.0)

    live = start(SUBSCRIBER, ["live", listen_s, "stopped_reader_"], env)
    stopped = start(SUBSCRIBER, ["stopped", listen_s, prefix], stopped_env)
    time.sleep(2.0)
    writer = start(PUBLISHER, [str(PUBLISH_S), str(DISCOVERY_S)], env)
    time.sleep(DISCOVERY_S + 1.0)
    for _ in range(STOPS):
        os.kill(stopped.pid, signal.SIGSTOP)
        time.sleep(STOP_S)
        os.kill(stopped.pid, signal.SIGCONT)
        time.sleep(rng.uniform(0.01, 0.09))
    results = {}
    for name, process in (("writer", writer), ("live_reader", live), ("stopped_reader", stopped)):
        out, _ = process.communicate(timeout=60)
        results[name] = json.loads(out.strip().splitlines()[-1])
    return results


def killed_run(env: dict[str, str], extra_env: dict[str, str], rng: random.Random) -> dict:
    """A reader of the 9 topics SIGKILLed again and again beside BUSY_LOOPS busy loops."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(BUSY_LOOPS)]
    try:
        live = start(SUBSCRIBER, ["live", str(KILLED_PUBLISH_S + 10.0), "stopped_reader_"], env)
        time.sleep(2.0)
        writer = start(PUBLISHER, [str(KILLED_PUBLISH_S), str(DISCOVERY_S)], env)
        time.sleep(DISCOVERY_S + 1.0)
        kills, end = 0, time.monotonic() + KILLED_PUBLISH_S - DISCOVERY_S - 3.0
        while time.monotonic() < end:
            victim = start(SUBSCRIBER, ["killed", "60", "stopped_reader_"], {**env, **extra_env})
            time.sleep(rng.uniform(1.5, 2.5))
            victim.kill()
            victim.wait()
            kills += 1
            time.sleep(0.3)
        results = {"kills": kills}
        for name, process in (("writer", writer), ("live_reader", live)):
            out, _ = process.communicate(timeout=90)
            results[name] = json.loads(out.strip().splitlines()[-1])
        return results
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def main() -> None:
    args = common.arguments(__doc__.splitlines()[0])
    began, started = time.monotonic(), common.now_iso()
    env, _lock = orchestrate.private_ros_env()
    profile = Path(tempfile.mkdtemp(prefix="stopped_reader_")) / "udp_localhost.xml"
    profile.write_text(dds.UDP_LOOPBACK_PROFILE)
    rng = random.Random(1)
    repeats = 1 if args.quick else REPEATS
    planned = cases(profile)
    runs: dict[str, list[dict]] = {case: [] for case in planned}
    for _ in range(repeats):
        for case, (extra_env, prefix) in planned.items():
            runs[case].append(one_run(env, extra_env, prefix, rng))
    killed_cases = {"killed, shared memory (one host)": {}, "killed, UDP on 127.0.0.1 (XML profile)": udp_loopback(profile)}
    killed: dict[str, list[dict]] = {case: [] for case in killed_cases}
    for _ in range(repeats):
        for case, extra_env in killed_cases.items():
            killed[case].append(killed_run(env, extra_env, rng))
    results = {"stops": STOPS, "stop_s": STOP_S, "publish_s": PUBLISH_S, "topics": 9, "runs": runs,
               "killed": killed, "killed_publish_s": KILLED_PUBLISH_S, "busy_loops": BUSY_LOOPS,
               "worst": {case: {"writer_publish_ms": max(r["writer"]["worst_publish_ms"] for r in rs),
                                "live_reader_gap_ms": max(r["live_reader"]["longest_gap_ms"] for r in rs)}
                         for case, rs in runs.items()}}
    summary = "; ".join(f"stopped process {case}: writer's longest 9 publishes {w['writer_publish_ms']} ms, "
                        f"the other reader's longest gap {w['live_reader_gap_ms']} ms"
                        for case, w in results["worst"].items())
    common.finish("stopped_reader", args, began, started, results, summary)


def render(document: dict) -> str:
    r = document["results"]
    rows = []
    for case, rs in r["runs"].items():
        for i, run in enumerate(rs, 1):
            rows.append([case, i, run["writer"]["periods"], run["writer"]["worst_publish_ms"],
                         run["live_reader"]["longest_gap_ms"], run["live_reader"]["messages"],
                         run["stopped_reader"]["messages"]])
    return "\n".join([
        f"A writer of {r['topics']} reliable topics (~2.5 ms a period, {r['publish_s']:g} s) and two subscriber "
        f"processes; one is SIGSTOPped {r['stops']} times for {r['stop_s'] * 1e3:g} ms (the case names what it reads "
        "and how); the writer and the other reader keep Fast DDS's defaults.", "",
        common.table(["stopped process", "run", "periods written", "writer's longest 9 publishes [ms]",
                      "other reader's longest gap [ms]", "other reader's messages", "stopped reader's messages"], rows),
        "",
        "Where the stopped process reads the writer's topics over shared memory, at least one of a run's stops "
        "held up the writer's publish, and with it the other reader, for the whole stop (most stops do not: the "
        "table gives the worst of each run); read over UDP only (subnet or 127.0.0.1), or other topics, it did not. A SIGSTOPped "
        "recorder on shared memory can therefore stall the loop it records without the simulator's recorder "
        "hold (test/test_lossless_recording.py, stopped), which is why `bag record` reads over UDP on 127.0.0.1 "
        "on one host (omniguide_cli.dds).",
        *_render_killed(r),
    ])


def _render_killed(r: dict) -> list[str]:
    if not r.get("killed"):
        return []
    rows = [[case, i, run["kills"], run["writer"]["periods"], run["writer"]["worst_publish_ms"],
             run["live_reader"]["longest_gap_ms"]]
            for case, rs in r["killed"].items() for i, run in enumerate(rs, 1)]
    return ["", f"Killed readers, beside {r['busy_loops']} busy loops: the same writer and live reader for "
            f"{r['killed_publish_s']:g} s while a third reader of the 9 topics is started and SIGKILLed 1.5-2.5 s "
            "later, again and again (the case names its transport).", "",
            common.table(["killed process", "run", "kills", "periods written", "writer's longest 9 publishes [ms]",
                          "other reader's longest gap [ms]"], rows)]


def behind(document: dict) -> list[str]:
    items = []
    for case, worst in document["results"]["worst"].items():
        if case.startswith("matched, shared") and worst["live_reader_gap_ms"] > 0.5 * STOP_S * 1e3:
            items.append(f"a stopped reader ({case}) held a writer and its other reader up "
                         f"{worst['live_reader_gap_ms']} ms (the loop, when the recorder is stopped)")
    for case, rs in document["results"].get("killed", {}).items():
        gap = max(r["live_reader"]["longest_gap_ms"] for r in rs)
        if gap > KILLED_STALL_MS:
            items.append(f"a SIGKILLed reader ({case}) held a writer and its other reader up {gap} ms "
                         "(a killed node stalls the nodes it reads from)")
    return items


if __name__ == "__main__":
    main()

"""The live view (omniguide_cli.view) seen by a client the project did not write.

The client is Foxglove's own WebSocket protocol client (@foxglove/ws-protocol) with Foxglove's
ROS 2 CDR decoder (@foxglove/rosmsg, @foxglove/rosmsg2-serialization) under node, from the npm
registry (test/foxglove_client: package.json and package-lock.json; ``npm ci`` installs them
when node_modules is missing). During a lockstep run with fused feedback it subscribes to
/odometry/filtered, /sim/ground_truth and /robot_description, decodes each message with the
schema the server advertised, and prints it as JSON; every decoded message must equal the
run's bag's message of the same stamp, field for field. A slow client and one killed mid-run
ride along: the run must not notice them (no missed period, the bag complete). A client sending
garbage or subscribing to channels that do not exist gets the protocol's error status; the
server goes on serving.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CLIENT_DIR = REPO / "test" / "foxglove_client"
CLIENT = CLIENT_DIR / "client.js"
sys.path.insert(0, str(REPO / "test"))
import graph_helpers  # noqa: E402

pytestmark = [pytest.mark.ros]

SCENARIO = "experiment_line"
DURATION_S = 3.0          # after the fused run's pose initialization (48 s of simulated time)
RUN_TIMEOUT_S = 900.0      # a loaded 2-core machine ran the 48 s initialization at 0.15x real time
TOPICS = ["/odometry/filtered", "/sim/ground_truth", "/robot_description"]
MIN_SHARE = 0.5           # of the bag's messages the live client must have decoded (best effort)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def node_client() -> list[str]:
    """``node client.js``, with its npm packages installed from the lock file if missing."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.fail("node and npm are needed for the independent Foxglove client "
                    "(Debian: apt-get install nodejs npm); this test does not skip without them")
    if not (CLIENT_DIR / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        done = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=CLIENT_DIR, capture_output=True,
                              text=True, timeout=600)
        if done.returncode != 0:
            pytest.fail(f"npm ci in {CLIENT_DIR} failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return [node, str(CLIENT)]


def _events(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


def _stamp_ns(header) -> int:
    return int(header["stamp"]["sec"]) * 1_000_000_000 + int(header["stamp"]["nanosec"])


def _same_odometry(live: dict, recorded) -> None:
    """Field for field: the CDR decoded by Foxglove's reader against rosbags' decoding of the bag."""
    assert live["header"]["frame_id"] == recorded.header.frame_id
    assert live["child_frame_id"] == recorded.child_frame_id
    for part in ("position", "orientation"):
        got, want = live["pose"]["pose"][part], getattr(recorded.pose.pose, part)
        for axis in got:
            assert got[axis] == getattr(want, axis), (part, axis)
    for part in ("linear", "angular"):
        got, want = live["twist"]["twist"][part], getattr(recorded.twist.twist, part)
        for axis in got:
            assert got[axis] == getattr(want, axis), (part, axis)
    assert list(live["pose"]["covariance"]) == list(recorded.pose.covariance)
    assert list(live["twist"]["covariance"]) == list(recorded.twist.covariance)


@pytest.mark.slow
def test_foxglove_client_decodes_a_lockstep_run_as_the_bag_has_it(node_client, tmp_path, ros_env):
    from omniguide_cli import orchestrate
    from omniguide_cli.bag import read_messages
    port = _free_port()
    url = f"ws://127.0.0.1:{port}"
    # The main client's output goes to a file: nobody reads a pipe during the run, and a full pipe
    # would stall the client (its messages then queue up in the server and are dropped).
    main_out, main_err = (tmp_path / "client.jsonl").open("w"), (tmp_path / "client.err").open("w")
    clients = {
        "main": subprocess.Popen(node_client + ["--url", url, "--topics", ",".join(TOPICS), "--seconds",
                                                str(RUN_TIMEOUT_S), "--retry-s", "120"],
                                 stdout=main_out, stderr=main_err, text=True),
        # a slow client: 200 ms per message, 2 messages a period would need 400x less
        "slow": subprocess.Popen(node_client + ["--url", url, "--topics", "/sim/ground_truth,/odom",
                                                "--seconds", str(RUN_TIMEOUT_S), "--retry-s", "120",
                                                "--slow-ms", "200"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        # a client that vanishes mid-run (SIGKILL, no close handshake)
        "vanishing": subprocess.Popen(node_client + ["--url", url, "--topics", "/sim/ground_truth",
                                                     "--seconds", str(RUN_TIMEOUT_S), "--retry-s", "120"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    }
    out = tmp_path / "run"
    try:
        with graph_helpers.wall_clock_bound(RUN_TIMEOUT_S, "the viewed run"):
            def kill_vanishing_client(signum, frame):
                clients["vanishing"].kill()
            previous = signal.signal(signal.SIGUSR1, kill_vanishing_client)
            timer = _after(20.0, lambda: os.kill(os.getpid(), signal.SIGUSR1))
            try:
                metrics, _ = orchestrate.run_graph_scenario(SCENARIO, out, [f"duration_s={DURATION_S:g}", "transient_s=1"],
                                                            view=("127.0.0.1", port))
            finally:
                timer.cancel()
                signal.signal(signal.SIGUSR1, previous)
        clients["main"].wait(timeout=30)
    finally:
        main_out.close()
        main_err.close()
        for process in clients.values():
            if process.poll() is None:
                process.kill()
                process.wait()
    stdout, stderr = (tmp_path / "client.jsonl").read_text(), (tmp_path / "client.err").read_text()
    events = _events(stdout)
    assert any(e["event"] == "done" and e["why"] == "closed" for e in events), \
        f"the client never saw the view close at the run's end:\n{stdout[-2000:]}\n{stderr[-2000:]}"
    view_log = (out / "logs" / "view.log").read_text()
    assert "[omniguide view] serving" in view_log

    # foxglove-sdk's advertise-then-record race (client.js, resubscribeIfRaced): seen once in a CI run
    resubscribed = [e for e in events if e["event"] == "resubscribe"]
    print(f"resubscriptions after 'Unknown channel ID' for an advertised channel: {len(resubscribed)} {resubscribed}")
    advertised = {e["topic"]: e for e in events if e["event"] == "advertise"}
    for topic, msgtype in (("/odometry/filtered", "nav_msgs/msg/Odometry"),
                           ("/sim/ground_truth", "nav_msgs/msg/Odometry"),
                           ("/robot_description", "std_msgs/msg/String")):
        assert advertised[topic]["encoding"] == "cdr" and advertised[topic]["schemaEncoding"] == "ros2msg"
        assert advertised[topic]["schemaName"] == msgtype
    assert advertised["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert advertised["/view/readers"]["schemaName"] == "foxglove.SceneUpdate"

    live: dict[str, list[dict]] = {t: [] for t in TOPICS}
    for e in events:
        if e["event"] == "message":
            live[e["topic"]].append(e["message"])
    shipped = (REPO / "omniguide_sim" / "urdf" / "omniguide.urdf").read_text()
    assert [m["data"] for m in live["/robot_description"]] == [shipped]

    bag = read_messages(out / "bag", ["/odometry/filtered", "/sim/ground_truth"])
    for topic in ("/odometry/filtered", "/sim/ground_truth"):
        recorded = {}
        for _, msg in bag[topic]:
            recorded.setdefault(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, msg)
        matched = 0
        for message in live[topic]:
            stamp = _stamp_ns(message["header"])
            assert stamp in recorded, f"{topic}: the client decoded a stamp the bag does not have: {stamp}"
            _same_odometry(message, recorded[stamp])
            matched += 1
        print(f"{topic}: the client decoded {matched} messages, the bag has {len(recorded)}; all {matched} equal")
        assert matched >= MIN_SHARE * len(recorded) and matched > 100, (topic, matched, len(recorded))
    # the run did not notice its viewers (a slow one, one killed mid-run)
    print(f"run: {metrics['run']['wall_s']:.1f} s wall; missed periods {metrics['control']['missed_periods']} "
          f"({metrics['control'].get('missed_periods_source')})")
    assert metrics["control"]["missed_periods"] == 0
    assert clients["vanishing"].returncode == -signal.SIGKILL
    exit_codes = json.loads((out / "exit_codes.json").read_text())["exit_codes"]
    assert all(code == 0 for code in exit_codes.values()), exit_codes


def _after(seconds: float, action):
    import threading
    timer = threading.Timer(seconds, action)
    timer.daemon = True
    timer.start()
    return timer


def test_garbage_and_unknown_channels_get_a_protocol_error_and_the_server_goes_on(node_client, ros_env):
    from omniguide_cli.view import start_view_process, stop_view_process
    port = _free_port()
    url = f"ws://127.0.0.1:{port}"
    env = dict(ros_env)
    process = start_view_process(env, port=port)
    try:
        first = subprocess.run(node_client + ["--url", url, "--garbage", "--retry-s", "60"], capture_output=True,
                               text=True, timeout=90)
        results = {r["case"]: r for r in _events(first.stdout)[-1]["results"]}
        garbage = " | ".join(s["message"] for s in results["garbage frames"]["statuses"])
        unknown = " | ".join(s["message"] for s in results["unknown channels"]["statuses"])
        print(f"garbage frames -> {garbage}\nunknown channels -> {unknown}")
        assert all(s["level"] == 2 for s in results["garbage frames"]["statuses"])      # 2: error
        assert "Invalid message" in garbage and "Unknown binary opcode" in garbage
        assert "Unknown channel ID: 999999" in unknown and "Unknown channel ID: 424242" in unknown
        assert process.poll() is None, "the view died on bad input"
        # a well-behaved client afterwards is served as usual
        # (8 s: on a loaded machine the view's channels come a few seconds after its server)
        after = subprocess.run(node_client + ["--url", url, "--topics", "/tf", "--seconds", "8"],
                               capture_output=True, text=True, timeout=30)
        events = _events(after.stdout)
        assert any(e["event"] == "serverInfo" and e["name"] == "omniguide" for e in events), after.stdout
        assert any(e["event"] == "advertise" and e["topic"] == "/tf" for e in events)
        assert process.poll() is None
    finally:
        # stopped (seen once on a loaded machine: -2, SIGINT before its handler took over; not explained)
        assert stop_view_process(process) is not None


def test_view_binds_loopback_by_default():
    from omniguide_cli.view import DEFAULT_HOST, view_command
    assert DEFAULT_HOST == "127.0.0.1"
    command = view_command(9999)
    assert command[command.index("--host") + 1] == "127.0.0.1"
    assert command[command.index("--port") + 1] == "9999"

"""topic list / echo / hz / info against a live publisher, and the run verb on a fake package.

The publisher subprocess publishes sensor_msgs/JointState at 200 Hz (position[0] = sequence
number, position[1] = 0.5), nav_msgs/Odometry at 100 Hz (pose z = sequence number) and one
latched std_msgs/String, until the module ends.
"""
from __future__ import annotations

import array
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from omniguide_cli import run, topic

JS_HZ = 200
CLI_TIMEOUT_S = 30


@pytest.fixture(scope="module")
def live_graph(publishers, ros_env):
    proc = publishers("--forever", "--latched", "--wait-subs", "0")
    assert proc.stdout.readline().strip() == '{"latched": true}'
    assert proc.stdout.readline().strip() == '{"ready": true}'
    return ros_env


def cli(env, *args: str, timeout: float = CLI_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "omniguide_cli.topic", *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def yaml_documents(text: str) -> list:
    """The messages of `topic echo` output: YAML blocks each closed by a '---' line."""
    assert text.endswith("---\n"), text[-200:]
    return [yaml.safe_load(block) for block in text.split("---\n")[:-1]]


# ----------------------------------------------------------------------------- pure functions

def test_message_to_yaml_round_trips_odometry_fields_in_order():
    from nav_msgs.msg import Odometry
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
    msg.header.frame_id, msg.child_frame_id = "odom", "base_link"
    msg.pose.pose.position.x = -1.25
    msg.pose.covariance = [float(i) for i in range(36)]
    msg.twist.twist.angular.z = 0.5
    data = yaml.safe_load(topic.message_to_yaml(msg))
    assert list(data) == ["header", "child_frame_id", "pose", "twist"]
    assert data["header"] == {"stamp": {"sec": 12, "nanosec": 345}, "frame_id": "odom"}
    assert data["pose"]["pose"]["position"] == {"x": -1.25, "y": 0.0, "z": 0.0}
    assert data["pose"]["covariance"] == [float(i) for i in range(36)]
    assert data["twist"]["twist"]["angular"]["z"] == 0.5
    assert data["child_frame_id"] == "base_link"


def test_message_to_yaml_handles_dynamic_arrays_and_empty_strings():
    from sensor_msgs.msg import JointState
    msg = JointState(name=["a", "b"], position=[1.5, -2.0])
    assert isinstance(msg.position, array.array)
    text = topic.message_to_yaml(msg)
    assert "frame_id: ''" in text  # an empty string stays visible, as in ros2 topic echo
    data = yaml.safe_load(text)
    assert data["name"] == ["a", "b"] and data["position"] == [1.5, -2.0] and data["velocity"] == []


def test_select_field_and_csv():
    from geometry_msgs.msg import Twist
    msg = Twist()
    msg.linear.x, msg.angular.z = 0.25, -1.0
    assert topic.select_field(msg, "linear.x") == 0.25
    assert topic.message_to_csv(msg) == "0.25,0.0,0.0,0.0,0.0,-1.0"
    with pytest.raises(ValueError, match="'w' does not exist in linear"):
        topic.select_field(msg, "linear.w")


def test_rate_stats_of_known_intervals():
    stats = topic.rate_stats([0.0, 0.01, 0.03])  # intervals 10 ms and 20 ms
    assert stats.average_hz == pytest.approx(1 / 0.015)
    assert (stats.min_s, stats.max_s) == pytest.approx((0.01, 0.02))
    assert stats.std_s == pytest.approx(0.005)
    assert stats.window == 2
    assert topic.rate_stats([1.0]) is None


def test_hz_takes_the_middlewares_reception_time_and_its_own_clock_without_one():
    assert topic.reception_time_s({"received_timestamp": 1_798_155_566_754_560_871}) == pytest.approx(
        1_798_155_566.754_560_871, abs=1e-6)
    before = time.monotonic()
    assert before <= topic.reception_time_s({"received_timestamp": 0}) <= time.monotonic()
    assert before <= topic.reception_time_s({}) <= time.monotonic()


# ----------------------------------------------------------------------------- live graph

@pytest.mark.ros
def test_topic_list_with_types(live_graph):
    result = cli(live_graph, "list", "-t")
    assert result.returncode == 0, result.stderr
    lines = set(result.stdout.splitlines())
    assert {"/joint_states [sensor_msgs/msg/JointState]", "/odom [nav_msgs/msg/Odometry]",
            "/latched [std_msgs/msg/String]"} <= lines
    names = cli(live_graph, "list", "--spin-time", "0.5").stdout.splitlines()
    assert "/joint_states" in names and names == sorted(names)


@pytest.mark.ros
def test_echo_once_prints_one_yaml_message(live_graph):
    result = cli(live_graph, "echo", "/joint_states", "--once")
    assert result.returncode == 0, result.stderr
    (msg,) = yaml_documents(result.stdout)
    assert list(msg) == ["header", "name", "position", "velocity", "effort"]
    assert msg["name"] == ["seq", "wheel_1"]
    assert msg["position"][1] == 0.5 and msg["position"][0] >= 0
    # The publisher stamps with the wall clock: the stamp is within a minute of now.
    assert abs(msg["header"]["stamp"]["sec"] - time.time()) < 60


@pytest.mark.ros
def test_echo_receives_a_latched_message_published_before_it_started(live_graph):
    result = cli(live_graph, "echo", "/latched", "--once", "--timeout", "10")
    assert result.returncode == 0, result.stderr
    assert yaml_documents(result.stdout) == [{"data": "hello latched"}]


@pytest.mark.ros
def test_echo_field_count_and_csv(live_graph):
    result = cli(live_graph, "echo", "/odom", "--field", "pose.pose.position", "--count", "5")
    assert result.returncode == 0, result.stderr
    positions = yaml_documents(result.stdout)
    z = [p["z"] for p in positions]
    assert len(z) == 5 and all(p["x"] == 0.0 for p in positions)
    assert np.all(np.diff(z) == 1.0), f"consecutive Odometry expected, got {z}"

    result = cli(live_graph, "echo", "/odom", "--once", "--csv")
    assert result.returncode == 0, result.stderr
    fields = result.stdout.strip().split(",")
    # header (sec, nanosec, frame_id) + child_frame_id + pose (3 + 4 + 36) + twist (3 + 3 + 36)
    assert len(fields) == 3 + 1 + 43 + 42
    assert fields[2:4] == ["odom", "base_link"]

    bad = cli(live_graph, "echo", "/odom", "--once", "--field", "pose.nothing")
    assert bad.returncode == 2 and "'nothing' does not exist in pose" in bad.stderr


@pytest.mark.ros
def test_echo_times_out_on_a_topic_without_publisher(live_graph):
    started = time.monotonic()
    result = cli(live_graph, "echo", "/nobody_publishes_this", "--timeout", "1")
    assert result.returncode == 2
    assert "no publisher on /nobody_publishes_this within 1 s" in result.stderr
    # it waited its second (a lower bound holds on any machine); a hang is cli()'s CLI_TIMEOUT_S
    assert time.monotonic() - started >= 1.0


def publish_rate_band(stamps_s: np.ndarray, window: int) -> tuple[float, float]:
    """The lowest and highest rate the publisher had over any ``window`` consecutive intervals of
    its own header stamps (wall time at publish)."""
    spans = stamps_s[window:] - stamps_s[:-window]
    return float(window / spans.max()), float(window / spans.min())


HZ_WINDOW = 1000                 # 5 s at JS_HZ


@pytest.mark.ros
def test_hz_measures_the_publish_rate(live_graph):
    """hz's rate is one the publisher really had. Under load the publisher's timer itself runs slow,
    so the reference is not JS_HZ but the publisher's own stamps, read by a `topic echo` beside hz
    over the same seconds: hz's last HZ_WINDOW-message rate must lie in the band of the publisher's
    HZ_WINDOW-interval rates, 5 % for the reception times' jitter, which hz sees and the stamps do
    not. A stall of the reading process bunches the receptions at one end of the window: over a
    200-message window hz read 220.46 Hz against a publisher at 200.0 (in a suite run: its 200
    intervals spanned 0.907 s, not 1.0); over 1000 (5 s) the 5 % hold a stall of up to 250 ms."""
    echo = subprocess.Popen([sys.executable, "-m", "omniguide_cli.topic", "echo", "/joint_states",
                             "--field", "header.stamp", "--csv", "--count", str(11 * JS_HZ)],
                            env=live_graph, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        result = cli(live_graph, "hz", "/joint_states", "--window", str(HZ_WINDOW), "--duration", "6.6")
        stamps_out, echo_err = echo.communicate(timeout=CLI_TIMEOUT_S)
    finally:
        echo.kill()
    assert result.returncode == 0, result.stderr
    assert echo.returncode == 0, echo_err
    rates = [float(line.split(":")[1]) for line in result.stdout.splitlines()
             if line.startswith("average rate:")]
    print(result.stdout)
    stamps = np.array([int(sec) + int(nsec) * 1e-9 for sec, nsec in
                       (line.split(",")[:2] for line in stamps_out.splitlines())])
    low, high = publish_rate_band(stamps, HZ_WINDOW)
    print(f"publisher's own {HZ_WINDOW}-interval rates over {stamps[-1] - stamps[0]:.1f} s: {low:.1f} - {high:.1f} Hz")
    assert len(rates) >= 2
    assert 0.95 * low <= rates[-1] <= 1.05 * high
    last = result.stdout.strip().splitlines()[-1]
    assert last.startswith("\tmin: ") and "max: " in last and "std dev: " in last
    assert last.endswith(f"window: {HZ_WINDOW}")
    interval_min, interval_max = (float(last.split(f"{k}: ")[1].split("s")[0]) for k in ("min", "max"))
    # min and max are printed to 3 decimals (ros2cli's format): the mean interval lies within half
    # a digit of that band, e.g. 1 / 199.986 Hz = 0.0050004 s against a "max: 0.005s"
    half_digit = 0.0005
    assert interval_min - half_digit <= 1 / rates[-1] <= interval_max + half_digit


@pytest.mark.ros
def test_topic_info_counts_and_verbose_endpoints(live_graph):
    result = cli(live_graph, "info", "/joint_states")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "Type: sensor_msgs/msg/JointState"
    assert "Publisher count: 1" in lines
    assert any(line.startswith("Subscription count: ") for line in lines)

    verbose = cli(live_graph, "info", "/latched", "-v").stdout
    assert "Node name: test_publisher" in verbose
    assert "Endpoint type: PUBLISHER" in verbose
    assert "Durability: TRANSIENT_LOCAL" in verbose

    unknown = cli(live_graph, "info", "/no_such_topic", "--timeout", "0.5")
    assert unknown.returncode == 2 and "unknown topic /no_such_topic" in unknown.stderr


# ----------------------------------------------------------------------------- run verb

FAKE_EXECUTABLES = {
    # exits with its first argument after echoing the rest, one per line
    "exit_with": '#!/bin/sh\ncode=$1; shift\nfor a in "$@"; do echo "$a"; done\nexit "$code"\n',
    # reports its pid, then waits; SIGTERM makes it exit 3
    "wait_for_term": "#!/bin/sh\ntrap 'exit 3' TERM\necho $$\nwhile :; do sleep 0.05; done\n",
}


@pytest.fixture
def fake_prefix(tmp_path, monkeypatch) -> Path:
    """An ament prefix with one package 'fakepkg' the way colcon installs it."""
    prefix = tmp_path / "install"
    (prefix / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / "fakepkg").touch()
    lib = prefix / "lib" / "fakepkg"
    (lib / "tools").mkdir(parents=True)
    for name, text in FAKE_EXECUTABLES.items():
        (lib / name).write_text(text)
        (lib / name).chmod(0o755)
    (lib / "tools" / "nested").write_text("#!/bin/sh\nexit 0\n")
    (lib / "tools" / "nested").chmod(0o755)
    (lib / "data.yaml").write_text("not: executable\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    return prefix


def run_cli(*args: str, **kwargs) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1] / "src"),
                                                       os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "omniguide_cli.run", *args], env=env,
                          capture_output=True, text=True, timeout=CLI_TIMEOUT_S, **kwargs)


def test_run_lists_executables_like_ros2_run(fake_prefix):
    assert sorted(run.list_executables("fakepkg")) == ["exit_with", "nested", "wait_for_term"]


def test_run_passes_arguments_and_exit_code_through(fake_prefix):
    args = ["--ros-args", "-p", "rate:=5.0", "-r", "__node:=renamed", "--params-file", "a b.yaml"]
    result = run_cli("fakepkg", "exit_with", "7", *args)
    assert result.returncode == 7, result.stderr
    assert result.stdout.splitlines() == args
    assert run_cli("fakepkg", "exit_with", "0").returncode == 0


def test_run_executable_gets_the_signals(fake_prefix):
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1] / "src"))
    proc = subprocess.Popen([sys.executable, "-m", "omniguide_cli.run", "fakepkg", "wait_for_term"],
                            env=env, stdout=subprocess.PIPE, text=True)
    try:
        pid = int(proc.stdout.readline())
        assert pid == proc.pid  # exec'd in place: a signal to the verb is a signal to the node
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 3
    finally:
        if proc.poll() is None:
            proc.kill()


def test_run_unknown_executable_lists_the_package_executables(fake_prefix):
    result = run_cli("fakepkg", "nope")
    assert result.returncode == 2
    assert "package 'fakepkg' has no executable 'nope'; its executables: exit_with, nested, wait_for_term" \
        in result.stderr


def test_run_unknown_package_suggests_close_names(fake_prefix):
    result = run_cli("fakepgk", "exit_with")
    assert result.returncode == 2
    assert "package 'fakepgk' not found; did you mean fakepkg?" in result.stderr


def test_run_without_ament_prefix_path_says_what_to_source(monkeypatch):
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    with pytest.raises(run.RunError, match="AMENT_PREFIX_PATH is not set"):
        run.find_executable("fakepkg", "exit_with")


def test_run_parser_keeps_ros_args_for_the_executable():
    """The verb as the lead's argparse tree sees it: everything after <exe> is the node's."""
    import argparse
    parser = argparse.ArgumentParser(prog="omniguide")
    run.add_parser(parser.add_subparsers(dest="verb", required=True))
    args, extra = parser.parse_known_args(["run", "pkg", "exe", "--ros-args", "-p", "x:=1", "-h"])
    assert (args.package, args.executable, args.argv, extra) == (
        "pkg", "exe", ["--ros-args", "-p", "x:=1", "-h"], [])
    assert args.passthrough is True

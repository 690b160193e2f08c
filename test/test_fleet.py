"""A fleet (omniguide_cli.fleet): N robots on one floor, each its own graph under /robot_K, one
ZigBee emulator serving every robot's tag.

The pure parts (per-robot scenarios and parameters, the recorder's topic filter, the refusals)
run without ROS. The graph tests run two robots:

a: on dead reckoning, each robot of the fleet gives the one-robot run's metrics exactly (its loop
   is the one-robot loop, on a clock of its own), its bag holds its own topics only, and its
   frames are robot_K/odom and robot_K/base_link.
b: fused, the two robots' tags share the readers: /zigbee/rssi carries both tags, each robot's
   EKF fuses its own and counts the other's as another tag's, each robot initializes and
   localizes as well as it does alone.

Measured numbers are printed (pytest -s) with the prefix "[fleet]".
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import graph_helpers as gh  # noqa: E402

from omniguide_cli import fleet, run_params  # noqa: E402
from omniguide_cli.supervisor import namespace_ros_args  # noqa: E402

ODOM_RUN = ("controller.feedback=odom", "duration_s=8", "transient_s=2")
RUN_TIMEOUT_S = 900.0


def report(line: str) -> None:
    print(f"[fleet] {line}", flush=True)


# ------------------------------------------------------------------------------ without ROS
def test_robot_overrides_are_per_robot_and_refused_when_malformed():
    assert fleet.parse_robot_overrides(["2:seed=5", "2:initial_pose=[1,0,0]", "1:duration_s=3"], 2) == {
        2: ["seed=5", "initial_pose=[1,0,0]"], 1: ["duration_s=3"]}
    for bad in ("seed=5", "3:seed=5", "0:seed=5", "x:seed=5", "2:seed"):
        with pytest.raises(fleet.FleetError, match="--robot"):
            fleet.parse_robot_overrides([bad], 2)


def test_robot_k_runs_the_scenario_with_seed_plus_k_minus_1_and_its_own_overrides():
    scenarios = fleet.fleet_scenarios("experiment_line", 3, ["seed=7"], ["3:initial_pose=[1.0,2.0,0.5]"])
    assert [s.seed for s in scenarios] == [7, 8, 9]
    assert [list(s.initial_pose) for s in scenarios[:2]] == [list(scenarios[0].initial_pose)] * 2
    assert list(scenarios[2].initial_pose) == [1.0, 2.0, 0.5]
    assert fleet.fleet_scenarios("experiment_line", 2, [], ["2:seed=40"])[1].seed == 40
    with pytest.raises(fleet.FleetError, match="1..16"):
        fleet.fleet_scenarios("experiment_line", 0)


def test_a_fleet_scenario_names_its_robots_and_one_robots_graph_refuses_it(tmp_path):
    shipped = fleet.fleet_scenarios("museum_fleet")
    assert [s.initial_pose[:2] for s in shipped] == [(3.6, 4.0), (4.2, 5.5)] and [s.seed for s in shipped] == [3, 4]
    assert len(fleet.fleet_scenarios("museum_fleet", 3)) == 3
    assert [s.seed for s in fleet.fleet_scenarios("museum_fleet", None, [], ["2:seed=11"])] == [3, 11]
    from omniguide_cli import orchestrate
    with pytest.raises(ValueError, match="fleet of 2"):
        orchestrate.run_graph_scenario("museum_fleet", tmp_path / "one")
    assert not (tmp_path / "one").exists()


def test_a_robot_recorder_keeps_its_own_topics_and_the_shared_readings_only():
    command = fleet.robot_recorder_command(Path("/tmp/b"), "/robot_1", fused=True)
    exclude = re.compile(command[command.index("-e") + 1]).search
    kept = ["/robot_1/odom", "/robot_1/clock", "/robot_1/diagnostics", "/zigbee/rssi"]
    dropped = ["/robot_2/odom", "/robot_10/clock", "/diagnostics", "/clock", "/zigbee/rssi_other", "/rosout"]
    assert [t for t in kept if exclude(t)] == []
    assert [t for t in dropped if not exclude(t)] == []
    assert command[command.index("--namespace") + 1] == "/robot_1"
    ready = command[command.index("--ready-topics") + 1:]
    assert "/robot_1/clock" in ready and "/robot_1/odometry/filtered" in ready and "/zigbee/rssi" in ready
    assert not any(t.startswith("/robot_1/zigbee/rssi") for t in ready)


def test_a_robots_nodes_get_its_namespace_clock_frames_and_tag(tmp_path):
    assert namespace_ros_args("/robot_2") == ["-r", "__ns:=/robot_2", "-r", "/clock:=/robot_2/clock"]
    assert namespace_ros_args("") == namespace_ros_args("/") == []
    scenarios = fleet.fleet_scenarios("experiment_line", 2)
    params = [fleet.robot_run_params(k, s, tmp_path / "scenario.yaml", "lockstep")
              for k, s in enumerate(scenarios, start=1)]
    assert [p["ekf"]["tag_id"] for p in params] == [0, 1]
    assert [p["localizer"]["tag_id"] for p in params] == [0, 1]
    assert {p[n]["frame_prefix"] for p in params[1:] for n in ("simulator", "bridge", "controller", "ekf")} == {"robot_2/"}
    # A fleet's wall-clock fail-safes wait as long as its simulator waits for a period (2 s), where
    # the one-robot lockstep run's watchdog waits 500 ms and its feedback timeout 0.5 s.
    one = run_params.build_run_params(scenarios[0], tmp_path / "scenario.yaml", "lockstep")
    run_params.relax_watchdog_for_lockstep(one)
    assert (one["bridge"]["watchdog_timeout_ms"], one["controller"]["feedback_timeout_s"]) == (500, 0.5)
    for p in params:
        wait_s = p["simulator"]["lockstep_timeout_s"]
        assert wait_s == 2.0
        assert p["bridge"]["watchdog_timeout_ms"] == 1000 * wait_s and p["controller"]["feedback_timeout_s"] == wait_s
        assert p["ekf"]["wheel_cmd_timeout_s"] == wait_s
    emulator = fleet.shared_emulator_params(params)
    base = scenarios[0].seed
    assert emulator["tags"] == ["robot_1", "robot_2"] and emulator["tag_seeds"] == [base, base + 1]
    assert emulator["use_sim_time"] is False and emulator["seed"] == params[0]["zigbee_emulator"]["seed"]
    fleet.write_robot_params_file(tmp_path / "p.yaml", "/robot_2", params[1])
    document = yaml.safe_load((tmp_path / "p.yaml").read_text())
    assert list(document) == [f"/robot_2/{n}" for n in fleet.ROBOT_NODES]
    assert document["/robot_2/simulator"]["ros__parameters"]["frame_prefix"] == "robot_2/"


@pytest.mark.parametrize("extra, says", [(["--hosts", "robot,infra"], "--hosts"), (["--no-bag"], "--no-bag"),
                                         (["--mode", "realtime"], "--mode realtime")])
def test_a_fleet_refuses_what_only_one_robot_does_in_one_line(tmp_path, extra, says):
    done = subprocess.run([sys.executable, "-m", "omniguide_cli", "scenario", "run", "experiment_line", "--out",
                           str(tmp_path), "--robots", "2", *extra], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "--robots" in lines[0], done.stderr
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------ the graph
def run_fleet(out: Path, robots: int, overrides) -> dict:
    with gh.wall_clock_bound(RUN_TIMEOUT_S, f"fleet of {robots} {list(overrides)}"):
        return fleet.run_fleet("experiment_line", out, robots, list(overrides))


def _seconds(stamp) -> float:
    return round(stamp.sec + stamp.nanosec * 1e-9, 6)


def robot_metrics(out: Path, k: int) -> dict:
    import json
    return json.loads((out / f"robot_{k}" / "metrics.json").read_text())


def bag_of(out: Path, k: int) -> dict:
    from omniguide_cli.bag import read_messages
    return read_messages(out / f"robot_{k}" / "bag", None)


@pytest.mark.ros
@pytest.mark.slow
def test_a_each_robot_of_a_fleet_on_dead_reckoning_is_the_one_robot_run(graph_domain, tmp_path):
    one = gh.run_graph("experiment_line", tmp_path / "one", list(ODOM_RUN), timeout_s=RUN_TIMEOUT_S)
    two = run_fleet(tmp_path / "fleet", 2, ODOM_RUN)
    cost = two["cost"]["per_robot"]
    report(f"a experiment_line odom 8 s: tracking rms {one['tracking']['rms_cm']!r} one robot / "
           + " / ".join(f"{r['tracking']['rms_cm']!r}" for r in two["per_robot"].values())
           + f" fleet; wall {one['run']['wall_s']:.1f} s alone, " + ", ".join(
               f"{k} {c['wall_s']:.1f} s ({c['cpu_s_per_sim_s']:.2f} CPU s per sim s)" for k, c in cost.items()))
    for k in (1, 2):
        alone, in_fleet = one, robot_metrics(tmp_path / "fleet", k)
        for key in ("mean_cm", "rms_cm", "max_cm", "heading_rms_deg", "n_samples"):
            assert in_fleet["tracking"][key] == alone["tracking"][key], (k, key)
        assert in_fleet["localization"]["odom_rms_cm"] == alone["localization"]["odom_rms_cm"]
        assert in_fleet["bag"]["lost_messages"] == 0 and in_fleet["control"]["missed_periods"] == 0
        topics = bag_of(tmp_path / "fleet", k)
        assert all(t.startswith(f"/robot_{k}/") for t in topics), sorted(topics)
        # 801 periods (0 to 8 s) on each; a period the simulator re-published because its answer took
        # over lockstep_resend_s of wall time (a busy machine) is recorded twice, with the same stamp
        clock_stamps = [_seconds(m.clock) for _, m in topics[f"/robot_{k}/clock"]]
        odom_stamps = [_seconds(m.header.stamp) for _, m in topics[f"/robot_{k}/odom"]]
        assert sorted(set(clock_stamps)) == sorted(set(odom_stamps)) and len(set(odom_stamps)) == 801
        assert len(clock_stamps) - 801 <= 3 and len(odom_stamps) - 801 <= 3, (len(clock_stamps), len(odom_stamps))
        _, odom = topics[f"/robot_{k}/odom"][-1]
        assert (odom.header.frame_id, odom.child_frame_id) == (f"robot_{k}/odom", f"robot_{k}/base_link")
        _, truth = topics[f"/robot_{k}/sim/ground_truth"][-1]
        assert (truth.header.frame_id, truth.child_frame_id) == ("map", f"robot_{k}/base_link")
    assert set(cost) == {"robot_1", "robot_2"} and all(c["cpu_s"] > 0 for c in cost.values())
    assert two["fleet"]["tracking_rms_cm_max"] == two["fleet"]["tracking_rms_cm_mean"] == one["tracking"]["rms_cm"]
    assert two["fleet"]["lost_messages"] == 0
    # `omniguide report` of a fleet robot's bag: its namespace is in the bag's run info
    from omniguide_cli.report import report_from_bag
    again, _ = report_from_bag(tmp_path / "fleet" / "robot_2" / "bag", tmp_path / "again")
    assert again["tracking"] == robot_metrics(tmp_path / "fleet", 2)["tracking"]


FUSED_RUN = ("duration_s=10", "transient_s=2")
# Robot 2 starts 2.5 m from robot 1 on a line of its own: an EKF fusing the other tag would be
# metres off.
ROBOT_2_ELSEWHERE = ("2:initial_pose=[1.0,3.0,0.0]", "2:trajectory.start=[1.0,3.0]")
EKF_STATUS = "omniguide_localization: ekf"
BRIDGE_STATUS = "omniguide_fpga_bridge: sopc"
FUSED_RMS_BOUND_CM = 12.0   # measured 8.98 (robot 1, as alone) and 5.09 cm (robot 2)


def watchdog_trips(diagnostics: list) -> int:
    """The bridge's watchdog trips in a run's last /diagnostics: a wall-clock fail-safe, which a
    loaded machine can fire on a live controller; the tripped period runs at 0 V with the brakes."""
    return int(gh.diagnostic_values(diagnostics, BRIDGE_STATUS)["watchdog_trips"])


def ekf_timing(ekf: dict[str, str]) -> tuple[int, int]:
    """(late readings, late initial poses) of an EKF's last /diagnostics."""
    return int(ekf["late"]), int(ekf["late_resets"])


def stamped_pose(msg) -> tuple[float, float, float, float]:
    p = msg.pose.pose
    return gh.stamp_s(msg), p.position.x, p.position.y, p.orientation.z


def rssi_by_tag(topics: dict) -> dict[int, int]:
    """Readings per tag id on /zigbee/rssi (no tag_id channel: tag 0)."""
    counts: dict[int, int] = {}
    for _, msg in topics.get("/zigbee/rssi", []):
        channels = {c.name: list(c.values) for c in msg.channels}
        for tag in channels.get("tag_id", [0.0] * len(msg.points)):
            counts[int(tag)] = counts.get(int(tag), 0) + 1
    return counts


@pytest.mark.ros
@pytest.mark.slow
def test_b_a_fused_fleet_shares_the_readers_and_each_ekf_fuses_its_own_tag(graph_domain, tmp_path):
    one = gh.run_graph("experiment_line", tmp_path / "one", list(FUSED_RUN), timeout_s=RUN_TIMEOUT_S)
    with gh.wall_clock_bound(RUN_TIMEOUT_S, "fused fleet of 2"):
        two = fleet.run_fleet("experiment_line", tmp_path / "fleet", 2, list(FUSED_RUN), list(ROBOT_2_ELSEWHERE))
    from omniguide_cli.bag import read_messages
    alone = read_messages(tmp_path / "one" / "bag", ["/zigbee/rssi", "/diagnostics", "/localization/initial_pose"])
    alone_rssi = rssi_by_tag(alone)
    fleet_rssi = {int(k): v for k, v in two["readings_by_tag"].items()}
    cost = two["cost"]
    report(f"b experiment_line fused 10 s: fused rms {one['localization']['fused_rms_cm']!r} cm alone / "
           + " / ".join(f"{r['localization']['fused_rms_cm']!r}" for r in two["per_robot"].values())
           + f" cm fleet; readings alone {alone_rssi}, fleet {fleet_rssi}; emulator {cost['zigbee_emulator_cpu_s']} CPU s; "
           + ", ".join(f"{k} {c['cpu_s_per_sim_s']:.2f} CPU s per sim s {c['cpu_s_by_node']}" for k, c in cost["per_robot"].items()))
    assert set(fleet_rssi) == {0, 1}
    timing = [ekf_timing(gh.diagnostic_values(alone["/diagnostics"], EKF_STATUS))]   # alone, robot 1, robot 2
    trips = [watchdog_trips(alone["/diagnostics"])]
    initial = {"alone": stamped_pose(alone["/localization/initial_pose"][-1][1])}
    for k in (1, 2):
        metrics = robot_metrics(tmp_path / "fleet", k)
        topics = bag_of(tmp_path / "fleet", k)
        assert rssi_by_tag(topics) == fleet_rssi, k           # every robot's recorder hears the one network
        ekf = gh.diagnostic_values(topics[f"/robot_{k}/diagnostics"], EKF_STATUS)
        other = 2 - k
        other_messages = sum(1 for _, msg in topics["/zigbee/rssi"]
                             if int({c.name: list(c.values) for c in msg.channels}["tag_id"][0]) == other)
        # its last /diagnostics (1 Hz wall) may precede the last few messages
        assert 0.95 * other_messages <= int(ekf["other_tag_messages"]) <= other_messages, (k, ekf)
        timing.append(ekf_timing(ekf))
        trips.append(watchdog_trips(topics[f"/robot_{k}/diagnostics"]))
        initial[f"robot_{k}"] = stamped_pose(topics[f"/robot_{k}/localization/initial_pose"][-1][1])
        assert metrics["bag"]["lost_messages"] == 0 and metrics["control"]["missed_periods"] == 0
        assert metrics["localization"]["init_error_cm"] < 25.0, metrics["localization"]
        assert metrics["localization"]["fused_rms_cm"] < FUSED_RMS_BOUND_CM, metrics["localization"]
        _, fused = topics[f"/robot_{k}/odometry/filtered"][-1]
        assert (fused.header.frame_id, fused.child_frame_id) == ("map", f"robot_{k}/base_link")
    # The localizer's initial pose is a function of the stamps alone (its readings and odometry are
    # the one-robot run's up to it), however late a loaded machine delivers them, as long as the
    # loop itself repeated: no watchdog trip braked a period of it. A fleet's watchdog waits as long
    # as its simulator does (relax_fail_safes_for_fleet), so there a trip is a stall the missed
    # periods above would have counted; the one-robot run's 500 ms one can trip on a busy machine
    # (seen in a fleet before its relaxation: a 0.83 s stall, and the initial poses 0.21 um apart).
    report(f"b EKF (late readings, late initial poses) alone / robot 1 / robot 2: {timing}; bridge watchdog "
           f"trips {trips}; initial poses {initial}")
    assert trips[1] == trips[2] == 0
    if trips[0] == 0:
        assert initial["robot_1"] == initial["alone"]
    else:
        assert initial["robot_1"][0] == initial["alone"][0], initial   # the stamp: the init move's schedule
    # Robot 1 is the one-robot run, reading for reading, while in both runs every reading reached the
    # EKF within rssi_delay_s and the initial pose before its stamp (README: the lockstep fused loop
    # repeats so): a late one is applied at a later period, and the periods between went out without it.
    robot_1 = robot_metrics(tmp_path / "fleet", 1)["localization"]["fused_rms_cm"]
    if timing[0] == timing[1] == (0, 0) and trips[0] == 0:
        assert robot_1 == one["localization"]["fused_rms_cm"]
    else:
        assert robot_1 == pytest.approx(one["localization"]["fused_rms_cm"], abs=1.0), timing
    # Tag 0 draws what the one-robot emulator drew: as many readings (its route may differ by the
    # late readings' few millimetres, which moves no reading across the sensitivity).
    assert fleet_rssi[0] == alone_rssi[0]

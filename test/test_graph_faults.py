"""Faults on the ROS 2 graph: bad commands, bad parameters, a dead controller, the register socket.

* f: the simulator and the bridge run in lockstep with a scripted stand-in for the controller (a
  probe node answering every /odom with the next command of a script that mixes good volts
  with NaN, inf, wrong-length and absurd ones); node start-ups with broken parameter files.
* g: the whole graph runs; the controller is SIGKILLed mid-run: watchdog, 0 V, brakes, stop.
* h: the bridge's TCP register socket, on the bridge of f.

Measured numbers are printed (pytest -s) with the prefix "[faults]".
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import graph_helpers as gh  # noqa: E402

pytestmark = [pytest.mark.ros]

VOLTAGE_LIMIT = 24.0
DAC_LSB = 2 * VOLTAGE_LIMIT / 4096
WATCHDOG_S = 0.1
# The scripted rig's watchdog: a loaded machine delays the test's scripted controller by tens of
# ms (seen: 5 of 10 commands later than 100 ms at load 15), far below this.
RIG_WATCHDOG_MS = 1000
WATCHDOG_SLACK_S = 0.1           # scheduling slack allowed on a loaded 2-core machine (measured: ~10 ms)
GOOD = [1.5, -1.5, 1.5, -1.5]
NAN, INF = float("nan"), float("inf")
# One command per period; every refused one is followed by a good one (which re-arms the
# watchdog the refusal tripped, clearing the latched faults). The script ends with absurd volts
# then NaN, so the faults of both (and the clamped DAC codes) are still there to read at the end.
SCRIPT = [
    ("good", GOOD), ("nan", [NAN, 1.0, 1.0, 1.0]),
    ("good", GOOD), ("inf", [1.0, INF, 1.0, 1.0]),
    ("good", GOOD), ("-inf", [1.0, 1.0, -INF, 1.0]),
    ("good", GOOD), ("short", [1.0, 1.0, 1.0]),
    ("good", GOOD), ("long", [1.0, 1.0, 1.0, 1.0, 1.0]),
    ("good", GOOD), ("empty", []),
    ("good", GOOD), ("absurd", [1e6, -1e6, 1e6, -1e6]),
    ("good", GOOD), ("absurd", [-1e6, 1e6, -1e6, 1e6]),
    ("nan", [NAN, NAN, NAN, NAN]),
]
REFUSED = {"nan", "inf", "-inf", "short", "long", "empty"}
NODE_START_TIMEOUT_S = 90.0    # generous: the machine may be shared
BAD_STARTS_AT_ONCE = 3


def report(line: str) -> None:
    print(f"[faults] {line}", flush=True)


def joint_state(stamp, effort):
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = ["wheel_1", "wheel_2", "wheel_3", "wheel_4"]
    msg.effort = [float(v) for v in effort]
    return msg


class ScriptedController:
    """Answers each new /odom period with the next command of ``script``, then falls silent."""

    def __init__(self, probe: gh.Probe, script) -> None:
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import JointState
        self.script = list(script)
        self.sent: list[tuple[float, str, list[float]]] = []
        self.answered: set[float] = set()
        self.finished_at: float | None = None   # wall time of the last command
        self.pub = probe.publisher("/wheel_cmd", JointState)
        probe.on("/odom", Odometry, self.on_odom)

    def on_odom(self, msg) -> None:
        stamp = gh.stamp_s(msg)
        if stamp in self.answered or len(self.sent) >= len(self.script):
            return
        self.answered.add(stamp)
        kind, effort = self.script[len(self.sent)]
        self.pub.publish(joint_state(msg.header.stamp, effort))
        self.sent.append((stamp, kind, effort))
        if self.done:
            self.finished_at = time.monotonic()

    @property
    def done(self) -> bool:
        return len(self.sent) == len(self.script)


# ------------------------------------------------------------------------------------------
# The simulator + bridge rig, driven by the scripted controller (f and h)
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def rig(ros_domain, ros_env, tmp_path_factory):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    out = tmp_path_factory.mktemp("sopc_rig")
    params_file, params = gh.scenario_params_file(
        "experiment_line", out, ["controller.feedback=odom"],
        edits={"simulator": {"duration_s": 0.0, "autostart": False}, "bridge": {"watchdog_timeout_ms": RIG_WATCHDOG_MS}})
    assert params["bridge"]["voltage_limit"] == VOLTAGE_LIMIT
    with gh.quiet_domain(ros_domain) as domain, gh.Probe(domain) as probe:
        env = dict(ros_env, ROS_DOMAIN_ID=str(domain))
        for topic, msg_type in (("/sim/motor_voltage", JointState), ("/diagnostics", DiagnosticArray),
                                ("/odom", Odometry)):
            probe.record(topic, msg_type)
        controller = ScriptedController(probe, SCRIPT)
        with gh.Nodes(out, params_file, env, ["simulator", "bridge"]) as nodes:
            gh.start_loop(probe, ["simulator", "bridge"], subscribers=("/sim/wheel_states",), publishers=("/odom",),
                          nodes_timeout_s=NODE_START_TIMEOUT_S)
            gh.wait_for(lambda: controller.done, 120.0, "the scripted commands to go out")
            # The silent end trips the watchdog (within RIG_WATCHDOG_MS) and the sim runs on at
            # 0 V: wait for a /diagnostics round (1 Hz) of both nodes from after that.
            settled = controller.finished_at + RIG_WATCHDOG_MS / 1000.0 + 0.5
            for name in ("omniguide_fpga_bridge", "omniguide_sim"):
                gh.wait_for(lambda: gh.diagnostic_values(
                    [(w, m) for w, m in probe.received("/diagnostics") if w > settled], name), 10.0,
                    f"/diagnostics of {name}")
            nodes.assert_alive()
            yield probe, controller, nodes


def motor_voltages(probe: gh.Probe) -> dict[float, list[np.ndarray]]:
    by_stamp: dict[float, list[np.ndarray]] = {}
    for _, msg in probe.received("/sim/motor_voltage"):
        by_stamp.setdefault(gh.stamp_s(msg), []).append(np.asarray(msg.effort, dtype=float))
    return by_stamp


def late_commands(probe: gh.Probe, controller: ScriptedController) -> set[int]:
    """Indices into ``controller.sent`` of accepted commands whose period the watchdog had
    answered with 0 V before they came: a tripped watchdog answers every new period at once, and
    the command that re-arms it may come after its period's wheel states did (a race a loaded
    machine loses more often)."""
    voltages = motor_voltages(probe)
    return {i for i, (stamp, kind, _) in enumerate(controller.sent)
            if kind not in REFUSED and voltages.get(stamp) and np.all(voltages[stamp][0] == 0.0)}


def test_f_refused_and_absurd_commands_never_reach_the_sim(rig):
    probe, controller, nodes = rig
    voltages = motor_voltages(probe)
    every = [v for values in voltages.values() for v in values]
    peak = max(float(np.max(np.abs(v))) for v in every)
    report(f"f {len(every)} /sim/motor_voltage messages, peak |v| {peak:.4f} V, "
           f"{sum(k in REFUSED for _, k, _ in controller.sent)} refused and "
           f"{sum(k == 'absurd' for _, k, _ in controller.sent)} absurd commands sent")
    assert all(v.shape == (4,) and np.all(np.isfinite(v)) for v in every)
    assert peak <= VOLTAGE_LIMIT
    late = late_commands(probe, controller)
    for i, (stamp, kind, effort) in enumerate(controller.sent):
        answers = voltages.get(stamp, [])
        assert answers, f"no motor voltage for the period at t={stamp} ({kind})"
        if i in late:
            continue
        for v in answers:
            if kind in REFUSED:      # the period ran on the watchdog's 0 V
                assert np.all(v == 0.0), (kind, v)
            elif kind == "absurd":   # clamped to the DAC's end codes: -24 V and 24 V - 1 LSB
                assert np.all(np.abs(v) >= VOLTAGE_LIMIT - 1.5 * DAC_LSB), v
                assert np.array_equal(np.sign(v), np.sign(effort)), (v, effort)
            else:                    # a good command is passed through to within one DAC step
                assert np.max(np.abs(v - np.asarray(effort))) <= DAC_LSB, (v, effort)
    report(f"f {len(late)} accepted command(s) came after the watchdog had run their period at 0 V: {sorted(late)}")
    # Only while the watchdog was still tripped: right after a refusal, or after such a command.
    assert all(controller.sent[i - 1][1] in REFUSED or i - 1 in late for i in late), sorted(late)


def test_f_refusals_are_counted_and_saturation_flagged(rig):
    from omniguide_core.sopc.registers import Fault, RegisterMap, StatusBit
    probe, controller, nodes = rig
    refused = sum(kind in REFUSED for _, kind, _ in controller.sent)
    absurd = sum(kind == "absurd" for _, kind, _ in controller.sent)
    bridge = gh.diagnostic_values(probe.received("/diagnostics"), "omniguide_fpga_bridge")
    sim = gh.diagnostic_values(probe.received("/diagnostics"), "omniguide_sim")
    report(f"f bridge diagnostics {bridge}; simulator diagnostics {sim}")
    assert refused == sum(kind in REFUSED for kind, _ in SCRIPT) and absurd == 2
    assert int(bridge["rejected_commands"]) == refused
    assert int(bridge["rejected_register"]) == refused
    assert int(bridge["saturated_commands"]) == absurd
    # Each refusal left its period to the watchdog, which trips anew, unless the good command
    # before it came late: the still-tripped watchdog may then have answered the refusal's
    # period too before that command re-armed it (seen with a 100 ms watchdog at load 15: 5 late,
    # 5 trips for 7 refusals).
    late = late_commands(probe, controller)
    still_tripped = sum(1 for i, (_, kind, _) in enumerate(controller.sent) if kind in REFUSED and i - 1 in late)
    report(f"f watchdog trips {bridge['watchdog_trips']} for {refused} refusals, {still_tripped} after a late command")
    assert int(bridge["watchdog_trips"]) >= refused - still_tripped
    assert int(sim["rejected_voltages"]) == 0            # the sim never saw a bad voltage
    registers = RegisterMap()
    with gh.RegisterClient(gh.register_socket_from_log(nodes.log("bridge"))) as client:
        rejected = client.read(registers.offset_of("REJECTED_COMMANDS")).value
        faults = Fault(client.read(registers.offset_of("FAULT_FLAGS")).value)
        status = StatusBit(client.read(registers.offset_of("STATUS")).value)
        dac = [client.read(registers.offset_of(f"DAC{i}")).value for i in range(4)]
    report(f"f registers: REJECTED_COMMANDS {rejected}, FAULT_FLAGS {faults!r}, STATUS {status!r}, DAC {dac}")
    assert rejected == refused
    assert Fault.NAN_COMMAND in faults and Fault.DAC_SATURATION in faults and Fault.WATCHDOG in faults
    assert StatusBit.DAC_SATURATED in status and StatusBit.WATCHDOG_TRIPPED in status
    assert dac == [0, 4095, 0, 4095]                     # the last absurd command, clamped end to end


# ------------------------------------------------------------------------------------------
# Start-up refusals (f)
# ------------------------------------------------------------------------------------------

# case -> (node, edits of the config/ files ros2 run would give it (gh.REMOVE: leave the key out),
#          what its one [FATAL] line must say)
BAD_PARAMS = {
    "rate_hz_string": ("controller", {"rate_hz": "fast"}, ["'rate_hz'"]),
    "k_two_ints": ("controller", {"k": [1, 2]}, ["'k'"]),
    "k_two_floats": ("controller", {"k": [1.0, 2.0]}, ["'k'", "3"]),
    "unstable_k_rate": ("controller", {"rate_hz": 100.0, "k": [278.57, 148.5, 37.5]},
                        ["unstable", "'k'/'rate_hz'", "K*T < 1"]),
    "controller_misspelled_key": ("controller", {"feedbak_timeout_s": 0.5},
                                  ["unknown parameter 'feedbak_timeout_s'", "did you mean 'feedback_timeout_s'"]),
    "bridge_watchdog_zero": ("bridge", {"watchdog_timeout_ms": 0}, ["'watchdog_timeout_ms'", "> 0"]),
    "bridge_pose_two_values": ("bridge", {"initial_pose": [1.0, 2.0]}, ["'initial_pose'"]),
    "simulator_mode": ("simulator", {"mode": "fast"}, ["'mode'", "lockstep"]),
    "missing_params_file": ("controller", None, ["params file", "no_such_params.yaml"]),
    # One missing key per node executable: its own file's, or robot.yaml's for a node that uses it.
    "simulator_missing_key": ("simulator", {"physics_rate_hz": gh.REMOVE},
                              ["'physics_rate_hz' missing", "config/simulator.yaml"]),
    "bridge_missing_robot_key": ("bridge", {"encoder_ppr": gh.REMOVE}, ["'encoder_ppr' missing", "config/robot.yaml"]),
    "controller_missing_key": ("controller", {"feedback_timeout_s": gh.REMOVE},
                               ["'feedback_timeout_s' missing", "config/controller.yaml"]),
    "zigbee_emulator_missing_key": ("zigbee_emulator", {"dropout_prob": gh.REMOVE},
                                    ["'dropout_prob' missing", "config/localization.yaml"]),
    "localizer_missing_key": ("localizer", {"calibrated_readers": gh.REMOVE},
                              ["'calibrated_readers' missing", "config/zigbee_calibration.yaml"]),
    "ekf_missing_key": ("ekf", {"gate_sigma": gh.REMOVE}, ["'gate_sigma' missing", "config/localization.yaml"]),
}


@pytest.fixture(scope="module")
def refused_starts(ros_env, tmp_path_factory):
    """Every bad start of BAD_PARAMS, BAD_STARTS_AT_ONCE at a time (15 node processes importing
    rclpy at once on 2 busy cores took more than 90 s each): case -> (exit code, output, wall
    seconds it had exited within)."""
    out = tmp_path_factory.mktemp("bad_params")
    pending = list(BAD_PARAMS.items())
    running: dict[str, tuple[subprocess.Popen, float]] = {}
    results = {}
    try:
        while pending or running:
            while pending and len(running) < BAD_STARTS_AT_ONCE:
                case, (node, edits, _) = pending.pop(0)
                path = out / ("no_such_params.yaml" if edits is None else f"{case}.yaml")
                if edits is not None:
                    gh.config_params_file(path, node, edits)
                running[case] = (gh.start_node_process(node, path, ros_env), time.monotonic())
            case = next(iter(running))
            proc, started = running.pop(case)
            output, _ = proc.communicate(timeout=NODE_START_TIMEOUT_S)
            results[case] = (proc.returncode, output, time.monotonic() - started)
    finally:
        for proc, _ in running.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=5)
    return results


@pytest.mark.parametrize("case", list(BAD_PARAMS))
def test_f_bad_parameter_stops_the_node_at_start_with_exit_code_2(refused_starts, case):
    code, output, seconds = refused_starts[case]
    fatal = [line for line in output.splitlines() if line.startswith("[FATAL] configuration error")]
    report(f"f {case}: exit {code} within {seconds:.1f} s: {fatal[0] if fatal else output[-300:]}")
    assert code == 2, output
    assert len(fatal) == 1, output
    for needle in BAD_PARAMS[case][2]:
        assert needle in fatal[0]
    assert "Traceback" not in output


# ------------------------------------------------------------------------------------------
# g: SIGKILL the controller mid-run
# ------------------------------------------------------------------------------------------

KILL_AT_SIM_S = 5.0
STOP_WITHIN_S = 2.0             # the issue's bound: under 1 cm/s within 2 s of the trip
STOPPED_M_S = 0.01


def test_g_killed_controller_trips_the_watchdog_and_the_brakes_stop_the_robot_within_2_s(private_domain_env, tmp_path):
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from omniguide_ros.convert import odometry_to_state
    # Start on the line's reference so the robot cruises at 0.2 m/s when the controller dies.
    params_file, params = gh.scenario_params_file(
        "experiment_line", tmp_path, ["initial_pose=[0.0, 0.0, 0.7853982]", "transient_s=1", "controller.feedback=odom"],
        edits={"simulator": {"duration_s": 0.0, "autostart": False}})
    assert params["bridge"]["watchdog_timeout_ms"] == 100
    with gh.quiet_domain(int(private_domain_env["ROS_DOMAIN_ID"])) as domain, \
            gh.Probe(domain, name="graph_test_kill_probe") as probe:
        # On UDP (gh.sigkill_env): on shared memory, seen once in a suite run beside two busy
        # loops, the dead controller's locked port held the bridge's first 0 V 3007 ms.
        env = gh.sigkill_env(private_domain_env, domain)
        for topic, msg_type in (("/wheel_cmd", JointState), ("/sim/motor_voltage", JointState),
                                ("/sim/ground_truth", Odometry)):
            probe.record(topic, msg_type)
        # When the controller sent each command and the bridge each voltage (DDS source
        # timestamps, the system clock of both): the watchdog's delay, free of this probe's own
        # receive lag on a busy machine (seen: 83 ms between receive times for a 100 ms watchdog).
        sent: dict[str, list[tuple[int, JointState]]] = {"/wheel_cmd": [], "/sim/motor_voltage": []}
        for topic in sent:
            probe.on(topic, JointState, lambda msg, info, t=topic: sent[t].append((info["source_timestamp"], msg)))
        with gh.Nodes(tmp_path, params_file, env, ["simulator", "bridge", "controller"]) as nodes:
            gh.start_loop(probe, ["simulator", "bridge", "controller"], subscribers=("/odom",),
                          nodes_timeout_s=NODE_START_TIMEOUT_S)

            gh.assert_on_udp(nodes, "controller")
            gh.wait_for(lambda: gh.sim_time(probe) >= KILL_AT_SIM_S, 30.0, f"sim time {KILL_AT_SIM_S} s")
            killed_at = time.monotonic()
            os.kill(nodes.process("controller").pid, signal.SIGKILL)
            assert nodes.process("controller").wait(timeout=5) == -signal.SIGKILL
            gh.wait_for(lambda: any(np.all(np.asarray(m.effort) == 0.0) for w, m in
                                    probe.received("/sim/motor_voltage") if w > killed_at), 5.0, "0 V")
            tripped_stamp = next(gh.stamp_s(m) for w, m in probe.received("/sim/motor_voltage")
                                 if w > killed_at and np.all(np.asarray(m.effort) == 0.0))
            gh.wait_for(lambda: gh.sim_time(probe) >= tripped_stamp + STOP_WITHIN_S + 0.1, 30.0, "the stop")
            assert nodes.alive("simulator") and nodes.alive("bridge")
            bridge_log = nodes.log("bridge")
            sim_log = nodes.log("simulator")
    commands = probe.received("/wheel_cmd")
    voltages = probe.received("/sim/motor_voltage")
    truth = probe.received("/sim/ground_truth")
    last_command = max(w for w, _ in commands)
    first_zero = next(w for w, m in voltages if w > last_command and np.all(np.asarray(m.effort) == 0.0))
    last_sent = max(t for t, _ in sent["/wheel_cmd"])
    latency = (next(t for t, m in sent["/sim/motor_voltage"] if t > last_sent and np.all(np.asarray(m.effort) == 0.0))
               - last_sent) * 1e-9
    after = [np.asarray(m.effort) for w, m in voltages if w >= first_zero]
    # The 0 V period and the truth from then on, by sim time.
    states = {gh.stamp_s(m): odometry_to_state(m) for _, m in truth}
    t_trip = tripped_stamp
    speed = {t: math.hypot(*state[2][:2]) for t, state in states.items() if t >= t_trip}
    v_trip = speed[t_trip]
    v_stop = speed[min(speed, key=lambda t: abs(t - (t_trip + STOP_WITHIN_S)))]
    stopped_after = next(t - t_trip for t in sorted(speed) if speed[t] < STOPPED_M_S)
    report(f"g watchdog: first 0 V sent {latency * 1e3:.1f} ms after the last /wheel_cmd was sent "
           f"({(first_zero - killed_at) * 1e3:.1f} ms after SIGKILL); speed {v_trip:.4f} m/s at the trip, "
           f"below {STOPPED_M_S * 100:g} cm/s {stopped_after:.2f} s later, {v_stop:.5f} m/s at "
           f"{STOP_WITHIN_S:g} s (unbraked, 0 V alone would take {_unbraked_stop_s(states[t_trip]):.1f} s)")
    assert "watchdog: no /wheel_cmd for 100 ms" in bridge_log and "brakes applied" in bridge_log
    assert "wheel brakes applied" in sim_log
    assert WATCHDOG_S - 0.015 <= latency <= WATCHDOG_S + WATCHDOG_SLACK_S
    assert len(after) > 100 and all(np.all(v == 0.0) for v in after)
    assert v_trip > 0.15
    speeds = [speed[t] for t in sorted(speed)]
    assert all(b <= a + 1e-3 for a, b in zip(speeds, speeds[1:])), "the robot sped up at 0 V"
    assert stopped_after <= STOP_WITHIN_S
    assert all(v < STOPPED_M_S for t, v in speed.items() if t >= t_trip + STOP_WITHIN_S)


def _unbraked_stop_s(state) -> float:
    """How long the core model of the plant takes to fall below 1 cm/s at 0 V with no brake."""
    from omniguide_core.platform.dynamics import OmniDynamics
    from omniguide_core.platform.params import RobotParams
    _, pose, velocity = state
    plant = OmniDynamics(RobotParams())
    x = np.concatenate([pose, velocity])
    for k in range(1, 3001):
        for _ in range(10):
            x = plant.step(x, np.zeros(4), 0.001)
        if math.hypot(x[3], x[4]) < STOPPED_M_S:
            return k * 0.01
    return float("inf")


# ------------------------------------------------------------------------------------------
# h: the TCP register socket (on the bridge of f)
# ------------------------------------------------------------------------------------------

def test_h_register_socket_answers_and_refuses_bad_requests(rig):
    from omniguide_core.sopc.protocol import decode_response
    from omniguide_core.sopc.registers import MAP_ID, ErrorCode, RegisterMap
    probe, controller, nodes = rig
    registers = RegisterMap()
    from_log = gh.register_socket_from_log(nodes.log("bridge"))
    diag = gh.diagnostic_values(probe.received("/diagnostics"), "omniguide_fpga_bridge")
    assert from_log is not None and diag["tcp_address"] == f"{from_log[0]}:{from_log[1]}"
    assert from_log[0] == "127.0.0.1"
    with gh.RegisterClient(from_log) as client:
        ident = client.read(registers.offset_of("ID"))
        assert (ident.status, ident.value) == (ErrorCode.OK, MAP_ID)
        rejected_before = client.read(registers.offset_of("REJECTED_COMMANDS")).value
        for name in ("ID", "STATUS", "REJECTED_COMMANDS", "QEP0"):
            answer = client.write(registers.offset_of(name), 1)
            assert (answer.status, answer.value) == (ErrorCode.READ_ONLY, 0), name
        assert client.read(registers.offset_of("REJECTED_COMMANDS")).value == rejected_before
        assert client.read(0x02).status == ErrorCode.UNALIGNED
        assert client.write(0x0A, 1).status == ErrorCode.UNALIGNED
        assert client.read(0x100).status == ErrorCode.OUT_OF_MAP
        assert client.read(registers.offset_of("ID")).value == MAP_ID   # the connection survives those
    with gh.RegisterClient(from_log) as client:
        reply = client.send_raw(b"\xde\xad\xbe\xef\x00\x00\x00\x00")
        assert decode_response(reply).status == ErrorCode.BAD_MAGIC
        assert client.closed_by_peer()   # a stream with a bad magic cannot be re-synchronised
    odom_before = probe.count("/odom")
    with gh.RegisterClient(from_log) as client:
        assert client.read(registers.offset_of("ID")).value == MAP_ID
    gh.wait_for(lambda: probe.count("/odom") > odom_before + 20, 10.0, "the bridge to keep publishing /odom")
    nodes.assert_alive()
    report(f"h register socket {from_log[0]}:{from_log[1]}: ID 0x{ident.value:08X}; READ_ONLY, UNALIGNED, "
           f"OUT_OF_MAP and BAD_MAGIC answered; bridge alive, /odom flowing")

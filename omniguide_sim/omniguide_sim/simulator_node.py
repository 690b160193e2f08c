"""omniguide_sim simulator: the PyBullet platform, driven by the voltages the bridge outputs.

Publishes the wheel shaft angles and rates (what the encoders see), the ground truth (map frame,
for evaluation only) and /clock. Two modes:

* lockstep (default): publish period k, wait for the motor voltages stamped for period k, step the
  physics one control period, repeat. Deterministic for a given seed, as fast as the graph allows.
  If the answer does not come, period k is re-published after ``lockstep_resend_s`` (discovery can
  lose a first message) and after ``lockstep_timeout_s`` the sim applies 0 V and counts a missed
  period, so a dead controller never hangs the simulation. With ``recorder_max_lag_s`` > 0 the
  bag recorder paces the loop: period k+1 is not published while the recorder's
  /recorder/progress (the last /clock it has written) is more than that far behind, so a recorder
  starved of CPU slows the run down instead of losing messages (the time held is counted).
* realtime: a wall timer steps the physics at ``real_time_factor`` with the latest voltage (the
  subscription keeps the newest only); a period stepped on a voltage older than itself is counted
  (late_voltage_periods). If no voltage
  comes for ``command_timeout_s`` (the bridge, the SoPC, is dead) the motor drivers drop to 0 V and
  the fail-safe brakes hold, as a real amplifier's enable watchdog does, until voltages return.
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger

from omniguide_core.node_params import SIMULATOR
from omniguide_core.platform.imperfections import imperfections_from_parameters
from omniguide_core.platform.params import RobotParams
from omniguide_core.platform.pybullet_plant import PyBulletPlant
from omniguide_ros.convert import (
    WHEEL_NAMES,
    RejectedMessage,
    check_stamp,
    finite_vector,
    make_joint_state,
    make_odometry,
    sec_to_time,
    tally,
    time_to_sec,
)
from omniguide_ros.params import declare_and_read
from omniguide_ros.qos import LATCHED, NEWEST_ONLY, RELIABLE
from omniguide_ros.runtime import FINAL_ACK_TIMEOUT_S, main_for, wall_timer

from .description import robot_description

# Per publisher at the end of the run, longer than a stop's (FINAL_ACK_TIMEOUT_S, for all
# publishers): no stop grace bounds this wait, and the final period is the bag's last. A reader
# sometimes acknowledges only on the writer's next heartbeat, about 2 s after the last sample
# (measured: 2 runs in 12): the first wait runs out, the second sees the ack.
FINAL_PERIOD_ACK_TIMEOUT_S = 2 * FINAL_ACK_TIMEOUT_S
FIRST_ANSWER_TIMEOUT_S = 30.0
MAX_CATCH_UP_PERIODS = 5
SCHEMA = SIMULATOR


class SimulatorNode(Node):
    def __init__(self) -> None:
        super().__init__("simulator")
        p = declare_and_read(self, SCHEMA)
        params = RobotParams.from_mapping({k: p[k] for k in RobotParams.__dataclass_fields__}, section="simulator")
        self.p = p
        self.base_frame = p["frame_prefix"] + "base_link"
        self.physics_steps_per_period = max(1, int(round(p["physics_rate_hz"] / p["control_rate_hz"])))
        self.period = self.physics_steps_per_period / p["physics_rate_hz"]
        # The body from the package's URDF, which /robot_description publishes (latched).
        self.robot_description, description = robot_description(params, self.get_logger())
        self.plant = PyBulletPlant(params, floor_mu=p["floor_mu"], physics_hz=p["physics_rate_hz"], gui=p["gui"],
                                   brake_torque=p["brake_torque_nm"], description=description,
                                   imperfections=imperfections_from_parameters(p))
        self.plant.reset(np.asarray(p["initial_pose"], dtype=float))
        self.bursts = _parse_bursts(p["slip_bursts"])
        self.voltage = np.zeros(4)
        self.voltage_stamp: float | None = None
        self.last_voltage_wall: float | None = None
        self.command_timed_out = False
        self.bridge_brake = False
        self.period_index = 0
        self.awaiting_since: float | None = None
        self.last_publish_wall = 0.0
        self.finished = False
        self.counters = {"periods": 0, "missed_periods": 0, "resends": 0, "rejected_voltages": 0,
                         "brake_applications": 0, "late_voltage_periods": 0, "command_timeouts": 0,
                         "recorder_holds": 0, "recorder_held_s": 0.0}
        self.recorded_until: float | None = None      # /recorder/progress: sim time the bag holds
        self.held_since: float | None = None          # wall time a period began waiting for it

        self.pub_clock = self.create_publisher(Clock, "/clock", RELIABLE)
        self.pub_wheels = self.create_publisher(JointState, "sim/wheel_states", RELIABLE)
        self.pub_truth = self.create_publisher(Odometry, "sim/ground_truth", RELIABLE)
        self.pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        self.pub_description = self.create_publisher(String, "robot_description", LATCHED)
        self.pub_description.publish(String(data=self.robot_description))
        # Lockstep answers every period; realtime's motor drivers follow the newest voltage. With a
        # queue of older ones, a loaded machine's simulator was still taking them 3.9 s of sim after
        # the bridge had died: stale commands, and command_timeout_s never fired.
        self.create_subscription(JointState, "sim/motor_voltage", self.on_voltage,
                                 RELIABLE if p["mode"] == "lockstep" else NEWEST_ONLY)
        self.create_subscription(Bool, "sim/wheel_brake", self.on_brake, LATCHED)
        self.paced_by_recorder = p["mode"] == "lockstep" and p["recorder_max_lag_s"] > 0.0
        if self.paced_by_recorder:
            self.create_subscription(Clock, "recorder/progress", self.on_recorder_progress, LATCHED)
        self.started_wall = time.monotonic()
        self.start_requested = p["autostart"]
        self.create_service(Trigger, "~/start", self.on_start)
        if p["mode"] == "lockstep":
            wall_timer(self, 0.02, self.lockstep_watch)
        else:
            wall_timer(self, self.period / p["real_time_factor"] / 2.0, self.realtime_tick)
        wall_timer(self, 1.0, self.publish_diagnostics)
        self.get_logger().info(
            f"simulator ready: mode={p['mode']} physics {p['physics_rate_hz']:g} Hz, period {self.period * 1e3:g} ms, "
            f"mu={p['floor_mu']:g}, start pose {p['initial_pose']}, "
            + ("ideal platform" if self.plant.imperfections is None else f"imperfect platform {self.plant.imperfections}"))

    def on_start(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = not self.start_requested
        response.message = "started" if response.success else "already started"
        self.start_requested = True
        self.started_wall = time.monotonic() - self.p["start_delay_s"]
        return response

    def ready_to_start(self) -> bool:
        return self.start_requested and time.monotonic() - self.started_wall >= self.p["start_delay_s"]

    # -- time -----------------------------------------------------------------------------
    @property
    def sim_time(self) -> float:
        return self.period_index * self.period

    def duration_reached(self) -> bool:
        return self.p["duration_s"] > 0.0 and self.sim_time >= self.p["duration_s"] - 1e-9

    # -- publishing -----------------------------------------------------------------------
    def publish_period(self) -> None:
        stamp = sec_to_time(self.sim_time)
        self.pub_clock.publish(Clock(clock=stamp))
        self.pub_wheels.publish(make_joint_state(stamp, self.base_frame, WHEEL_NAMES,
                                                 position=self.plant.wheel_angles,
                                                 velocity=self.plant.wheel_rates,
                                                 effort=self.plant.traction_forces))
        self.pub_truth.publish(make_odometry(stamp, "map", self.base_frame, self.plant.pose,
                                             self.plant.world_velocity))
        self.last_publish_wall = time.monotonic()

    # -- stepping -------------------------------------------------------------------------
    def advance(self, voltage: np.ndarray) -> None:
        """Apply ``voltage`` for one control period of physics, then publish the next period."""
        mu = _burst_mu(self.bursts, self.sim_time)
        self.plant.set_floor_mu(self.p["floor_mu"] if mu is None else mu)
        self.plant.step(voltage, self.physics_steps_per_period)
        self.period_index += 1
        self.counters["periods"] += 1
        if self.duration_reached():
            self.finish()
            return
        self.publish_next_period()

    def publish_next_period(self) -> None:
        """Publish the period the physics has reached, unless the recorder must catch up first."""
        if self.recorder_behind():
            if self.held_since is None:
                self.held_since = time.monotonic()
                self.counters["recorder_holds"] += 1
            self.awaiting_since = None
            return
        if self.held_since is not None:
            self.counters["recorder_held_s"] += time.monotonic() - self.held_since
            self.held_since = None
        self.publish_period()
        self.awaiting_since = time.monotonic()

    def recorder_behind(self) -> bool:
        if not self.paced_by_recorder:
            return False
        if self.recorded_until is None:
            return True   # not heard from the recorder yet (the orchestrator starts after it is ready)
        return self.sim_time - self.recorded_until > self.p["recorder_max_lag_s"] + 1e-9

    def on_recorder_progress(self, msg: Clock) -> None:
        self.recorded_until = time_to_sec(msg.clock)
        if self.held_since is not None and not self.finished:
            self.publish_next_period()

    def finish(self) -> None:
        self.publish_period()  # the final state, so recorders see the end of the run
        self.finished = True
        self.awaiting_since = None
        self.get_logger().info(f"scenario duration reached at t={self.sim_time:.3f} s; "
                               f"missed periods {self.counters['missed_periods']}")
        self.publish_diagnostics()
        # The final period must reach the bridge before this participant leaves: a reliable
        # sample published just before shutdown is otherwise lost for some readers at random.
        for publisher in (self.pub_clock, self.pub_wheels, self.pub_truth, self.pub_diag):
            publisher.wait_for_all_acked(Duration(seconds=FINAL_PERIOD_ACK_TIMEOUT_S))
        # Leave the graph: the orchestrator waits for this node to exit with 0.
        self.context.try_shutdown()

    def on_voltage(self, msg: JointState) -> None:
        try:
            voltage = finite_vector(msg.effort, 4, "/sim/motor_voltage effort")
        except RejectedMessage as exc:
            self.counters["rejected_voltages"] += 1
            self.get_logger().warn(f"rejected: {exc}", throttle_duration_sec=1.0)
            return
        lockstep = self.p["mode"] == "lockstep"
        stamp = time_to_sec(msg.header.stamp)
        if lockstep:
            try:   # a voltage answers the period it is stamped with: a later one was never published
                check_stamp(stamp, self.sim_time, 0.25 * self.period)
            except RejectedMessage as exc:
                tally(self.counters, "rejected_voltage_stamps")
                self.get_logger().warn(f"rejected: /sim/motor_voltage {exc}", throttle_duration_sec=1.0)
                return
        limit = self.plant.params.voltage_limit
        if np.any(np.abs(voltage) > limit):
            tally(self.counters, "clamped_voltages")   # the amplifier's rails
        self.voltage = np.clip(voltage, -limit, limit)
        self.voltage_stamp = stamp
        self.last_voltage_wall = time.monotonic()
        if self.command_timed_out:
            self.command_timed_out = False
            self.get_logger().info("/sim/motor_voltage back: the motor drivers follow it again")
            self.apply_brake()
        if not lockstep or self.finished or self.awaiting_since is None:
            return
        if abs(stamp - self.sim_time) > 0.25 * self.period:
            tally(self.counters, "stale_voltages")
            return  # an answer to an earlier period (a resend's duplicate): already applied
        self.advance(self.voltage)

    def on_brake(self, msg: Bool) -> None:
        self.bridge_brake = bool(msg.data)
        self.apply_brake()

    def apply_brake(self) -> None:
        """The brakes hold while the bridge commands them or while its voltages have timed out."""
        brake = self.bridge_brake or self.command_timed_out
        if brake != self.plant.brake_applied:
            self.counters["brake_applications"] += int(brake)
            self.get_logger().warn("wheel brakes applied" if brake else "wheel brakes released")
        self.plant.set_brake(brake)

    def check_command_timeout(self) -> None:
        """Realtime: no motor voltage for command_timeout_s (armed by the first): 0 V and the brakes."""
        if self.command_timed_out or self.last_voltage_wall is None:
            return
        silent_s = time.monotonic() - self.last_voltage_wall
        if silent_s <= self.p["command_timeout_s"]:
            return
        self.command_timed_out = True
        self.counters["command_timeouts"] += 1
        self.voltage = np.zeros(4)
        self.get_logger().error(f"no /sim/motor_voltage for {silent_s:.2f} s (command_timeout_s "
                                f"{self.p['command_timeout_s']:g}) at t={self.sim_time:.3f} s: motor drivers at 0 V, brakes applied")
        self.apply_brake()

    def lockstep_watch(self) -> None:
        if self.finished:
            return
        now = time.monotonic()
        if self.held_since is not None:
            return   # held for the recorder: nothing is awaited from the loop meanwhile
        if self.awaiting_since is None:
            if self.ready_to_start():
                self.publish_next_period()
            return
        timeout_s = self.p["lockstep_timeout_s"]
        if self.period_index == 0:
            # The first answer comes after the controller's own start-up work (its trajectory, the
            # first law step): on a loaded machine that took > 2 s, and a 0 V first period would
            # make the run differ from the same seed's unloaded run.
            timeout_s = max(timeout_s, FIRST_ANSWER_TIMEOUT_S)
        if now - self.awaiting_since >= timeout_s:
            self.counters["missed_periods"] += 1
            self.get_logger().warn(f"no motor voltage for t={self.sim_time:.3f} s within "
                                   f"{timeout_s:g} s: applying 0 V", throttle_duration_sec=2.0)
            self.advance(np.zeros(4))
        elif now - self.last_publish_wall >= self.p["lockstep_resend_s"]:
            self.counters["resends"] += 1
            self.publish_period()

    def realtime_tick(self) -> None:
        """Advance as many periods as wall time (x real_time_factor) says are due, at most a few:
        a timer alone drifts slow by the step's own cost."""
        if self.finished:
            return
        if self.awaiting_since is None:
            if not self.ready_to_start():
                return
            self.publish_period()
            self.awaiting_since = self.realtime_origin = time.monotonic()
            return
        self.check_command_timeout()
        due = int((time.monotonic() - self.realtime_origin) * self.p["real_time_factor"] / self.period)
        for _ in range(min(due - self.period_index, MAX_CATCH_UP_PERIODS)):
            if self.voltage_stamp is not None and self.voltage_stamp < self.sim_time - 0.25 * self.period:
                self.counters["late_voltage_periods"] += 1   # this period's answer has not come (yet)
            self.advance(self.voltage)
            if self.finished:
                return

    def publish_diagnostics(self) -> None:
        status = DiagnosticStatus(name="omniguide_sim: simulator", hardware_id="pybullet",
                                  level=DiagnosticStatus.OK, message=f"t={self.sim_time:.2f} s")
        if self.counters["missed_periods"]:
            status.level = DiagnosticStatus.WARN
            status.message += f", {self.counters['missed_periods']} missed periods"
        if self.command_timed_out:
            status.level = DiagnosticStatus.ERROR
            status.message += ", no motor voltage: 0 V and brakes (command timeout)"
        values = {**self.counters, "recorder_held_s": round(self.counters["recorder_held_s"], 3),
                  "brake_applied": self.plant.brake_applied}
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = sec_to_time(self.sim_time)
        self.pub_diag.publish(msg)

    def close(self) -> None:
        self.plant.close()


def _parse_bursts(flat: list[float]) -> list[tuple[float, float, float]]:
    if len(flat) <= 1:
        return []
    if len(flat) % 3:
        raise ValueError("parameter 'slip_bursts' must be triples [t_start, t_end, mu, ...]")
    return [(flat[i], flat[i + 1], flat[i + 2]) for i in range(0, len(flat), 3)]


def _burst_mu(bursts: list[tuple[float, float, float]], t: float) -> float | None:
    for start, end, mu in bursts:
        if start <= t < end:
            return mu
    return None


main = main_for(SimulatorNode)

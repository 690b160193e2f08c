"""omniguide_fpga_bridge bridge: the SoPC of Chapter 4 between the simulator and the controller.

Encoder side, once per control period (one /sim/wheel_states message): shaft angle -> encoder
counts (through the encoders' imperfections, ``encoder_*``: jitter, counts lost at speed) -> 18-bit QEP registers -> unwrapped counts -> wheel angle and speed -> dead reckoning
(2.14) -> /wheel_states (decoded) and /odom. A channel that stops counting while its motor is driven
and the other three wheels turn latches FAULT_ENCODER_FROZEN (the core's EncoderFreezeDetector); its
speed then comes from the other three (four omni wheels have one redundant), so /odom stays usable.
A wheel spinning faster than the DAC voltages can turn the wheels of a rolling robot, or wheel speeds
no rigid motion explains, set FAULT_WHEEL_SLIP while the slip lasts (the core's WheelSlipDetector).

Command side (/wheel_cmd, volts): refused when malformed or not finite (counted in
REJECTED_COMMANDS), else 12-bit DAC codes (clamped, saturation flagged) -> DAC registers -> the
analog voltages on /sim/motor_voltage. The watchdog (the register map's) drives every channel to
0 V when commands stop for WATCHDOG_TIMEOUT_MS, latches FAULT_WATCHDOG and applies the wheel
brakes (/sim/wheel_brake, latched; released when commands resume). It runs only while
a latched period waits for its command, so a simulator that pauses (lockstep, a slow step) is not
mistaken for a dead controller; a dead controller still trips it within its timeout.

The register map is also served over TCP (the lwIP socket of 4.2); see register_server.py.
"""
from __future__ import annotations

import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from omniguide_core.localization.dead_reckoning import DeadReckoner
from omniguide_core.node_params import BRIDGE
from omniguide_core.platform.kinematics import world_velocity_from_wheel_speeds
from omniguide_core.platform.params import RobotParams
from omniguide_core.platform.wheel_slip import WheelSlipDetector
from omniguide_core.scenario.realism import seeded_encoder_rng
from omniguide_core.sopc.client_allow_list import ClientAllowList
from omniguide_core.sopc.dac import DacCodec
from omniguide_core.sopc.encoder_errors import ImperfectEncoders, encoders_from_parameters
from omniguide_core.sopc.encoder_monitor import EncoderFreezeDetector, WheelVelocityEstimator
from omniguide_core.sopc.qep import QepUnwrapper, counts_to_wheel_angle, shaft_angle_to_counts
from omniguide_core.sopc.registers import ControlBit, Fault, RegisterMap
from omniguide_core.stamps import StampOrder, order_of
from omniguide_ros.convert import (
    WHEEL_NAMES,
    RejectedMessage,
    StampGuard,
    bounded_vector,
    check_stamp,
    clock_now_s,
    finite_vector,
    make_joint_state,
    make_odometry,
    tally,
    time_to_sec,
)
from omniguide_ros.params import declare_and_read
from omniguide_ros.qos import LATCHED, RELIABLE
from omniguide_ros.runtime import main_for, wall_timer

from .register_server import RegisterServer

SCHEMA = BRIDGE
WATCHDOG_TICK_S = 0.01


class BridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("bridge")
        p = declare_and_read(self, SCHEMA)
        self.p = p
        self.base_frame = p["frame_prefix"] + "base_link"
        self.odom_frame = p["frame_prefix"] + "odom"
        self.params = RobotParams.from_mapping({k: p[k] for k in RobotParams.__dataclass_fields__}, section="bridge")
        self.period = 1.0 / p["control_rate_hz"]
        self.lock = threading.Lock()  # the register map is shared with the TCP server thread
        self.registers = RegisterMap()
        self.registers.write(self.registers.offset_of("WATCHDOG_TIMEOUT_MS"), int(p["watchdog_timeout_ms"]))
        self.registers.write(self.registers.offset_of("ISR_PERIOD_US"), int(round(self.period * 1e6)))
        self.registers.write(self.registers.offset_of("CONTROL"),
                             int(ControlBit.ENABLE | ControlBit.FILTER_ENABLE | ControlBit.WATCHDOG_ENABLE))
        self.dac = DacCodec(bits=self.params.dac_bits, span_v=(-self.params.voltage_limit, self.params.voltage_limit))
        self.encoder_watch = EncoderFreezeDetector(p["control_rate_hz"])
        self.encoder_errors = encoders_from_parameters(p)
        # one jitter stream for the whole run: a restart of the encoder side does not replay it
        self.encoder_rng = seeded_encoder_rng(p["seed"]) if self.encoder_errors.noise_counts > 0 else None
        self.reset_encoder_side()
        self.last_wheel_wall: float | None = None
        self.sim_silent = False
        self.commands_seen = False
        self.watchdog_tripped = False
        self.last_tick = time.monotonic()
        self.stamps = StampGuard()
        self.counters = {"periods": 0, "commands": 0, "rejected_commands": 0, "rejected_wheel_states": 0,
                         "watchdog_trips": 0, "saturated_commands": 0, "brake_applications": 0,
                         "late_wheel_states": 0, "time_jumps_back": 0, "sim_timeouts": 0, "wheel_slips": 0}

        self.pub_motor = self.create_publisher(JointState, "sim/motor_voltage", RELIABLE)
        self.pub_brake = self.create_publisher(Bool, "sim/wheel_brake", LATCHED)
        self.brake_published: bool | None = None
        self.pub_wheels = self.create_publisher(JointState, "wheel_states", RELIABLE)
        self.pub_odom = self.create_publisher(Odometry, "odom", RELIABLE)
        self.pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        self.create_subscription(JointState, "sim/wheel_states", self.on_wheel_states, RELIABLE)
        self.create_subscription(JointState, "wheel_cmd", self.on_command, RELIABLE)
        wall_timer(self, WATCHDOG_TICK_S, self.on_watchdog_tick)
        wall_timer(self, 1.0, self.publish_diagnostics)
        self.server = None
        if p["tcp_enabled"]:
            self.server = RegisterServer(self.registers, self.lock, p["tcp_host"], p["tcp_port"],
                                         allow=ClientAllowList(p["tcp_allow"]))
            self.server.start()
        self.get_logger().info(
            f"bridge ready: {self.params.counts_per_wheel_rev} counts/wheel rev, {self.params.qep_bits}-bit QEP, "
            f"{self.params.dac_bits}-bit DAC over +-{self.params.voltage_limit:g} V, watchdog {p['watchdog_timeout_ms']} ms"
            + (f", register socket {self.server.address[0]}:{self.server.address[1]}" if self.server else ""))

    # -- encoder side -------------------------------------------------------------------------
    def reset_encoder_side(self) -> None:
        """Power-on state of the encoder chain: a restarted simulator or bag starts time over."""
        p = self.p
        self.unwrapper = [QepUnwrapper(bits=self.params.qep_bits) for _ in range(4)]
        # The encoders themselves, before the QEP counters: jitter and counts lost at speed.
        self.encoders = ImperfectEncoders(self.encoder_errors, self.encoder_rng)
        self.velocity = WheelVelocityEstimator(self.params, rate_hz=p["control_rate_hz"], window=p["velocity_window"])
        self.odometry = DeadReckoner(self.params, method=p["dead_reckoning"], initial_pose=p["initial_pose"],
                                     position_variance_per_metre=p["position_variance_per_metre"],
                                     heading_variance_per_metre=p["heading_variance_per_metre"],
                                     heading_variance_per_radian=p["heading_variance_per_radian"])
        self.slip_watch = WheelSlipDetector(self.params, p["control_rate_hz"], window_s=p["slip_window_s"],
                                            accel_margin=p["slip_accel_margin"], residual=p["slip_residual"],
                                            confirm_s=p["slip_confirm_s"],
                                            residual_confirm_s=p["slip_residual_confirm_s"])
        self.last_wheel_stamp = None           # the period the sim waits on (lockstep)
        self.last_wheel_msg_stamp = None
        self.answered_stamp = None             # the last period a voltage was sent for

    def on_wheel_states(self, msg: JointState) -> None:
        try:
            # Beyond MAX_ABS_STATE a shaft angle is no encoder's: its count would not even fit the latch.
            angles = bounded_vector(msg.position, 4, "/sim/wheel_states position")
        except RejectedMessage as exc:
            self.counters["rejected_wheel_states"] += 1
            self.get_logger().warn(f"rejected: {exc}", throttle_duration_sec=1.0)
            return
        self.last_wheel_wall = time.monotonic()
        if self.sim_silent:
            self.sim_silent = False
            self.get_logger().info("/sim/wheel_states back")
        try:   # a period far ahead would make every later one look late: the latch only moves forward
            stamp = self.stamps.check("/sim/wheel_states", time_to_sec(msg.header.stamp), clock_now_s(self))
        except RejectedMessage as exc:
            tally(self.counters, "rejected_wheel_stamps")
            self.get_logger().warn(f"rejected: /sim/wheel_states {exc}", throttle_duration_sec=1.0)
            return
        order = order_of(stamp, self.last_wheel_stamp, self.p["time_jump_back_s"])
        if order is StampOrder.RESEND:
            self.republish_for_resend()
            return
        if order is StampOrder.LATE:
            self.counters["late_wheel_states"] += 1
            return  # reordered: the QEP latch only moves forward
        if order is StampOrder.JUMP_BACK:
            self.counters["time_jumps_back"] += 1
            self.get_logger().warn(f"time jumped back from {self.last_wheel_stamp:.3f} s to {stamp:.3f} s "
                                   f"(a restarted simulator or bag): encoders and odometry start over")
            self.reset_encoder_side()
        dt = self.period if self.last_wheel_stamp is None else stamp - self.last_wheel_stamp
        counts = self.encoders.read(np.asarray(shaft_angle_to_counts(angles, self.params), dtype=np.int64), dt)
        with self.lock:
            for i, count in enumerate(counts):
                self.registers.set_qep(i, int(count))
            raw = [self.registers.read(self.registers.offset_of(f"QEP{i}")) for i in range(4)]
            driven = self.dac_volts()    # what the motors got over the period these counts end
        unwrapped = np.array([u.update(r) for u, r in zip(self.unwrapper, raw)], dtype=np.int64)
        omega = self.watch_encoders(unwrapped, self.velocity.update(unwrapped), driven)
        self.watch_slip(omega, driven)
        pose = self.odometry.update(omega, dt)
        self.last_wheel_stamp = stamp
        self.last_wheel_msg_stamp = msg.header.stamp
        self.counters["periods"] += 1
        wheel_angle = counts_to_wheel_angle(unwrapped, self.params)
        self.last_outputs = (make_joint_state(msg.header.stamp, self.base_frame, WHEEL_NAMES,
                                              position=wheel_angle, velocity=omega),
                             make_odometry(msg.header.stamp, self.odom_frame, self.base_frame, pose,
                                           world_velocity_from_wheel_speeds(pose[2], omega, self.params),
                                           pose_cov=self.odometry.covariance()))
        self.pub_wheels.publish(self.last_outputs[0])
        self.pub_odom.publish(self.last_outputs[1])

    def watch_encoders(self, unwrapped: np.ndarray, omega: np.ndarray, driven: np.ndarray) -> np.ndarray:
        """FAULT_FLAGS.ENCODER_FROZEN while a QEP channel is frozen (the core's EncoderFreezeDetector);
        the frozen wheel's speed from the other three, so the odometry stays usable."""
        frozen_before = self.encoder_watch.frozen.copy()
        with self.lock:
            newly = self.encoder_watch.update(unwrapped, driven)
            if self.encoder_watch.frozen.any():
                self.registers.set_fault(Fault.ENCODER_FROZEN)   # raised again after a CLEAR_FAULTS while it lasts
        for channel in newly:
            self.counters["encoder_freezes"] = self.counters.get("encoder_freezes", 0) + 1
            self.get_logger().error(f"QEP{channel} frozen: no count for {self.encoder_watch.periods} periods while "
                                    f"driven and the other wheels turn; its speed now comes from the other three")
        if not np.array_equal(frozen_before, self.encoder_watch.frozen):
            self.slip_watch.reset()    # a wheel's speed changed source: that step is no acceleration
        return self.encoder_watch.repair(omega)

    def watch_slip(self, omega: np.ndarray, driven: np.ndarray) -> None:
        """FAULT_FLAGS.WHEEL_SLIP while the core's WheelSlipDetector says a wheel slips (not latched)."""
        with self.lock:
            started = self.slip_watch.update(omega, driven)
            self.registers.set_wheel_slip(self.slip_watch.slipping)
        if started:
            self.counters["wheel_slips"] += 1
            self.get_logger().warn(f"wheel slip: speeds {np.round(omega, 2).tolist()} rad/s, beyond rolling "
                                   f"{np.round(self.slip_watch.outrun, 2).tolist()}, residual "
                                   f"{self.slip_watch.residual:.2f} rad/s", throttle_duration_sec=1.0)

    def dac_volts(self) -> np.ndarray:
        """The voltages the DACs drive now (the last period's command): call with the lock held."""
        return self.dac.code_to_voltage(np.asarray(self.registers.dac_output_codes()))

    def republish_for_resend(self) -> None:
        """The sim re-sent the period it waits on: repeat our outputs so the chain answers again."""
        outputs = getattr(self, "last_outputs", None)
        if outputs is not None:
            self.pub_wheels.publish(outputs[0])
            self.pub_odom.publish(outputs[1])
        if self.watchdog_tripped and self.answered_stamp == self.last_wheel_stamp:
            self.publish_motor_voltage(self.last_wheel_msg_stamp)

    # -- command side -------------------------------------------------------------------------
    def on_command(self, msg: JointState) -> None:
        try:
            volts = finite_vector(msg.effort, 4, "/wheel_cmd effort")
        except RejectedMessage as exc:
            with self.lock:
                self.registers.increment_rejected()
                self.registers.set_fault(Fault.NAN_COMMAND)
            self.counters["rejected_commands"] += 1
            self.get_logger().warn(f"rejected command: {exc}", throttle_duration_sec=1.0)
            return
        try:   # a command answers a latched period: one far ahead would disarm the watchdog
            check_stamp(time_to_sec(msg.header.stamp), max(clock_now_s(self), self.last_wheel_stamp or 0.0))
        except RejectedMessage as exc:
            tally(self.counters, "rejected_command_stamps")
            self.get_logger().warn(f"rejected command: /wheel_cmd {exc}", throttle_duration_sec=1.0)
            return
        codes, saturated = self.dac.voltage_to_code(volts)
        with self.lock:
            for i in range(4):
                self.registers.write(self.registers.offset_of(f"DAC{i}"), int(codes[i]))
                self.registers.set_dac_saturated(i, bool(saturated[i]))
            if self.watchdog_tripped:
                # Commands are back: re-arm (a real host would write CONTROL.CLEAR_FAULTS).
                self.registers.write(self.registers.offset_of("CONTROL"),
                                     int(self.registers.control | ControlBit.CLEAR_FAULTS))
        if self.watchdog_tripped:
            self.watchdog_tripped = False
            self.get_logger().info("commands resumed: watchdog re-armed")
        self.commands_seen = True
        self.counters["commands"] += 1
        self.counters["saturated_commands"] += int(np.any(saturated))
        self.publish_motor_voltage(msg.header.stamp)

    def publish_motor_voltage(self, stamp) -> None:
        with self.lock:
            codes = self.registers.dac_output_codes()
            brake = self.registers.brake_applied
        if brake != self.brake_published:
            # Before the voltage of the same period, so the sim steps that period braked.
            self.pub_brake.publish(Bool(data=brake))
            self.brake_published = brake
            self.counters["brake_applications"] += int(brake)
        volts = self.dac.code_to_voltage(np.asarray(codes))
        self.pub_motor.publish(make_joint_state(stamp, self.base_frame, WHEEL_NAMES, effort=volts))
        self.answered_stamp = max(time_to_sec(stamp), self.answered_stamp or 0.0)

    def waiting_for_command(self) -> bool:
        return self.last_wheel_stamp is not None and (self.answered_stamp is None
                                                       or self.last_wheel_stamp > self.answered_stamp)

    def on_watchdog_tick(self) -> None:
        now = time.monotonic()
        dt, self.last_tick = now - self.last_tick, now
        self.check_sim_silence(now)
        if not self.commands_seen or not self.waiting_for_command():
            return  # not armed before the first command: the sim's own start-up timeout covers that
        with self.lock:
            tripped = self.registers.tick(dt)
        if not tripped:
            return
        if not self.watchdog_tripped:
            self.watchdog_tripped = True
            self.counters["watchdog_trips"] += 1
            self.get_logger().error(f"watchdog: no /wheel_cmd for {self.p['watchdog_timeout_ms']} ms: "
                                    f"every DAC channel at 0 V, brakes applied")
        self.publish_motor_voltage(self.last_wheel_msg_stamp)  # 0 V: the DACs are held at midscale

    def check_sim_silence(self, now: float) -> None:
        """Flag a simulator (the hardware) that stopped sending encoder periods; keep serving."""
        if self.last_wheel_wall is None or self.sim_silent or now - self.last_wheel_wall <= self.p["sim_timeout_s"]:
            return
        self.sim_silent = True
        self.counters["sim_timeouts"] += 1
        with self.lock:
            self.registers.set_fault(Fault.SIM_TIMEOUT)
        self.get_logger().error(f"no /sim/wheel_states for {self.p['sim_timeout_s']:g} s: the simulator is silent")

    def publish_diagnostics(self) -> None:
        with self.lock:
            faults = self.registers.faults
            rejected = self.registers.read(self.registers.offset_of("REJECTED_COMMANDS"))
        status = DiagnosticStatus(name="omniguide_fpga_bridge: sopc", hardware_id="sopc-emulator")
        status.level = DiagnosticStatus.ERROR if Fault.WATCHDOG in faults else \
            DiagnosticStatus.WARN if faults else DiagnosticStatus.OK
        status.message = "watchdog tripped" if self.watchdog_tripped else (f"faults: {faults!r}" if faults else "ok")
        if self.sim_silent:
            status.level = DiagnosticStatus.ERROR
            status.message = f"simulator silent for {time.monotonic() - self.last_wheel_wall:.1f} s; " + status.message
        values = {**self.counters, "fault_flags": int(faults), "rejected_register": rejected,
                  "sim_silent": self.sim_silent}
        values["frozen_encoders"] = np.flatnonzero(self.encoder_watch.frozen).tolist()
        values["wheel_slip"] = self.slip_watch.slipping
        if self.server is not None:
            values["tcp_address"] = f"{self.server.address[0]}:{self.server.address[1]}"
            values["tcp_refused_clients"] = self.server.refused_clients
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)

    def close(self) -> None:
        if self.server is not None:
            self.server.stop()


main = main_for(BridgeNode)

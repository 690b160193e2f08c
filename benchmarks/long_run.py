"""long_run: hours of the museum tour on the graph in lockstep: counters, odometry, beta_hat, the filter's covariance and every node's memory.

Opt-in (``./omniguide bench long_run [--duration S]``, not part of the default set): the default
run is 7200 s of simulated time, over an hour of wall time on a 2-core machine.

* The tour: museum_tour's five exhibits, lap after lap (its ``stops`` repeated; each lap ends
  where it began, 106.6 s), for ``--duration`` simulated seconds (default 7200, --quick 300),
  on the graph in lockstep with no bag.
* Feedback ``fused`` (``--feedback``, set explicitly: museum_tour's own is fused too, since
  b1820c7): odom or truth start no localization nodes, so neither the EKF's covariance nor the
  memory of the ZigBee emulator, localizer and EKF would be measured. The fused run first initializes (2.3.3.5); the
  orchestrator adds that time to the run, and the covariance figures start after it.
* QEP: each wheel angle of /sim/wheel_states as encoder counts (omniguide_core.sopc), the
  distance the 18-bit counter travelled (sum of |delta counts|) / 2^18, and the times its value
  rolled over (the count crossed a multiple of 2^18, either way: a wheel at rest on a boundary
  rolls it back and forth), each of which the bridge must unwrap.
* No odometry jump: per window of DECIMATION periods, the planar distance /odom moved against the
  distance /sim/ground_truth moved (magnitudes: the odom frame's heading drift does not enter),
  and the same for the heading change.
* beta_hat (/controller/state) against the projection band beta_band x nominal r/k and its
  discrete-stability edge (AdaptiveBacksteppingController.upper_bound).
* /odometry/filtered: position std sqrt(max(P_xx, P_yy)) (as the EKF reports it), its maximum
  after the initialization and its mean and maximum over the first and the last 10 % of the
  time after it.
* Error against the ground truth (issue 14, point 5), per kept period after the initialization:
  the fused pose's (/odometry/filtered) and dead reckoning's (/odom, whose frame starts at the
  true start), position and heading; rms, mean and max over the first and the last 10 %. A
  bounded fused error keeps its last-10 % rms within 1.5x of its first while odometry drifts.
* ``--set KEY=VALUE``: scenario overrides for the tour (e.g. ``plant.profile=thesis_hall``).
* Memory: VmRSS of every node process every 10 s of wall time (benchmarks/_graph.py); the value
  60 s after the start, at the end, and the least-squares growth per simulated hour.

The probe is a node of its own in the orchestrator's process (benchmarks/_graph.py ProbeNode,
a single-threaded executor) and keeps one period in DECIMATION, the same periods on every topic.
It takes the messages serialized and reads only their header stamp (header_stamp_s) until a
period is kept. Each message still costs a Python callback: the orchestrator+probe takes about
20 % of a core, as much as a node (30 % on the supervisor's multi-threaded executor, fully
deserialized, in the first --quick run). It holds running extremes and sums, and the filter's
std in a float array (24 bytes per kept period, ~1.7 MiB for 2 h, in the orchestrator's memory).
"""
from __future__ import annotations

import json
import math
import struct
import time
from array import array
from dataclasses import fields
from pathlib import Path

import _common as common
import _graph
import numpy as np

SCENARIO = "museum_tour"
DEFAULT_DURATION_S = 7200.0
QUICK_DURATION_S = 300.0
FEEDBACK = "fused"
DECIMATION = 10              # one period in 10: 10 Hz at the tour's 100 Hz
EDGE_FRACTION = 0.1          # the first and the last 10 % of the time after the initialization
# An odometry step off by more than this in one window is a jump: at the tour's 0.2 m/s a window
# of 10 periods moves 2 cm, and a QEP unwrapping error would move it 1.7 m (2^17 counts).
JUMP_M = 0.05
# Judgements of behind(): the covariance "bounded" if its last-10 % mean is within 50 % of its
# first-10 % mean; memory "flat" below 10 MiB per simulated hour.
COVARIANCE_GROWTH_LIMIT = 1.5
ERROR_GROWTH_LIMIT = 1.5     # the fused error "bounded": last-10 % rms within 1.5x of the first's (issue 14)
FUSED_GAIN_MIN = 2.0         # fused at least 2x better than odometry alone over the last 10 % (issue 14)
PAIRING_HORIZON = 200        # kept periods a pose waits for its partner of the same period
RSS_FLAT_MIB_PER_HOUR = 10.0
WALL_PER_SIM_S = 2.0         # without a --budget-s: the wall limit per simulated second (RTF 0.5)
STARTUP_RESERVE_S = 120.0    # graph start-up, the stop and the figures, out of the budget


def options(parser) -> None:
    parser.add_argument("--duration", type=float, default=None,
                        help=f"simulated seconds of touring (default {DEFAULT_DURATION_S:g}, --quick {QUICK_DURATION_S:g})")
    parser.add_argument("--feedback", choices=("fused", "odom", "truth"), default=FEEDBACK,
                        help="the controller's feedback (default fused: the EKF's covariance needs the EKF)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a scenario override for the tour, e.g. plant.profile=thesis_hall (repeatable)")


def tour_overrides(duration_s: float) -> tuple[list[str], int, float]:
    """Scenario overrides for ``duration_s`` of museum_tour: its stops repeated for enough laps;
    also the number of laps and one lap's duration."""
    from omniguide_core.scenario.files import load_scenario
    from omniguide_core.scenario.schema import scenario_to_dict
    scenario = load_scenario(SCENARIO, [])
    lap_s = scenario.make_trajectory().duration
    laps = max(1, math.ceil(duration_s / lap_s))
    stops = scenario_to_dict(scenario)["trajectory"]["stops"]
    return [f"duration_s={duration_s:g}", f"trajectory.stops={json.dumps(stops * laps)}"], laps, lap_s


# ------------------------------------------------------------------------------ the probe

def robot_params(params: dict, section: str):
    """The RobotParams a node of the run holds (its ros__parameters carry them all)."""
    from omniguide_core.platform.params import RobotParams
    return RobotParams.from_mapping({f.name: params[f.name] for f in fields(RobotParams)}, section=section)


def adaptation_band(controller: dict) -> dict:
    """beta_hat's projection band for the run's controller parameters, as the law computes it:
    beta_band x nominal r/k, and its upper edge cut at the discrete-stability limit."""
    from omniguide_core.control.laws import AdaptiveBacksteppingController
    from omniguide_core.platform.params import ControllerGains
    nominal = robot_params(controller, "controller")
    gains = ControllerGains.from_mapping({f.name: controller[f.name] for f in fields(ControllerGains)})
    law = AdaptiveBacksteppingController(nominal, gains)
    return {"beta_nominal": nominal.beta, "beta_band": list(gains.beta_band), "low": law.beta_min,
            "high": law.beta_max, "stable_high": law.upper_bound(gains.period)}


class TourProbe:
    """Decimated subscriptions on a _graph.ProbeNode beside the supervisor's (callbacks one at a time)."""

    def __init__(self, supervisor_node, node_params: dict, decimation: int = DECIMATION) -> None:
        from omniguide_core.sopc.qep import counts_per_wheel_rev
        from omniguide_core.sopc.registers import QEP_BITS
        self.robot = robot_params(node_params["bridge"], "bridge")   # the bridge decodes the QEP counts
        self.band = adaptation_band(node_params["controller"])
        self.modulus = 1 << QEP_BITS
        self.counts_per_rev = counts_per_wheel_rev(self.robot)
        self.rate_hz = float(node_params["controller"]["rate_hz"])
        self.decimation = decimation
        self.ekf_cap_m = node_params["ekf"].get("max_position_std")
        self.last_stamp: float | None = None
        self.kept = {"wheel_states": 0, "odom": 0, "ground_truth": 0, "controller_state": 0, "filtered": 0}
        self.first_last = {name: [None, None] for name in self.kept}
        self.rejected_poses = 0
        self.wheel_names: list[str] = []
        self._last_counts: np.ndarray | None = None
        self.travel_counts: np.ndarray | None = None
        self.register_wraps: np.ndarray | None = None
        self._pending: dict[int, list] = {}
        self._last_pair: tuple[int, np.ndarray, np.ndarray] | None = None
        self.steps = {"compared": 0, "max_mismatch_m": 0.0, "at_s": None, "max_heading_mismatch_rad": 0.0,
                      "heading_at_s": None, "jumps": 0, "max_span_periods": 0, "truth_path_m": 0.0,
                      "odom_path_m": 0.0, "max_drift_m": 0.0}
        self.beta = {"samples": 0, "min": math.inf, "max": -math.inf, "saturated": 0}
        self.controller_counters: dict[str, float] = {}
        self.initial_pose_stamps: list[float] = []
        self.filtered = array("d")          # stamp, position std, heading std, per kept period
        # stamp, position error [m], |heading error| [rad] against the truth of the same period
        self.errors = {"fused": array("d"), "odometry": array("d")}
        self._truth_at: dict[int, np.ndarray] = {}
        self._fused_waiting: dict[int, np.ndarray] = {}
        self._probe = _graph.ProbeNode(supervisor_node, "long_run_probe")
        self._subscriptions = self._subscribe(self._probe.node)

    def _subscribe(self, node) -> list:
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import JointState

        from omniguide_ros.qos import LATCHED
        return [
            self._decimated(node, JointState, "/sim/wheel_states", "wheel_states", self._wheels),
            self._decimated(node, Odometry, "/odom", "odom", self._pose_handler(0)),
            self._decimated(node, Odometry, "/sim/ground_truth", "ground_truth", self._pose_handler(1)),
            self._decimated(node, JointState, "/controller/state", "controller_state", self._controller_state),
            self._decimated(node, Odometry, "/odometry/filtered", "filtered", self._filtered),
            node.create_subscription(PoseWithCovarianceStamped, "/localization/initial_pose", self._initial_pose,
                                     LATCHED),
        ]

    def close(self) -> None:
        self._probe.close()

    # -- helpers
    def sim_time(self) -> float | None:
        """The latest simulated time seen (stamps the RSS samples)."""
        return self.last_stamp

    def _decimated(self, node, msg_type, topic: str, name: str, handle):
        """A raw subscription that deserializes and hands on (msg, period, stamp) the kept periods only."""
        from rclpy.serialization import deserialize_message

        from omniguide_ros.qos import RELIABLE

        def callback(raw: bytes) -> None:
            stamp = header_stamp_s(raw)
            period = int(round(stamp * self.rate_hz))
            if period % self.decimation:
                return
            self.kept[name] += 1
            bounds = self.first_last[name]
            bounds[0] = period if bounds[0] is None else min(bounds[0], period)
            bounds[1] = period if bounds[1] is None else max(bounds[1], period)
            handle(deserialize_message(raw, msg_type), period, stamp)
        return node.create_subscription(msg_type, topic, callback, RELIABLE, raw=True)

    # -- QEP
    def _wheels(self, msg, period: int, stamp: float) -> None:
        from omniguide_core.sopc.qep import shaft_angle_to_counts
        self.last_stamp = stamp
        counts = shaft_angle_to_counts(np.asarray(msg.position, dtype=float), self.robot)
        if self._last_counts is None:
            self.wheel_names = list(msg.name)
            self.travel_counts = np.zeros_like(counts)
            self.register_wraps = np.zeros_like(counts)
        else:
            self.travel_counts += np.abs(counts - self._last_counts)
            # floor division: the register's value crossed a multiple of 2^18 (either way)
            self.register_wraps += np.abs(counts // self.modulus - self._last_counts // self.modulus)
        self._last_counts = counts

    # -- odometry against the truth
    def _pose_handler(self, slot: int):
        """Pairs /odom (slot 0) and the truth (slot 1) of the same period, then compares them."""
        from omniguide_ros.convert import RejectedMessage, checked_pose

        def handle(msg, period: int, stamp: float) -> None:
            try:
                pose = checked_pose(msg.pose.pose, "odom" if slot == 0 else "ground truth")
            except RejectedMessage:
                self.rejected_poses += 1
                return
            if slot == 1:
                self._truth_arrived(period, pose)
            pair = self._pending.setdefault(period, [None, None])
            pair[slot] = pose
            if pair[0] is not None and pair[1] is not None:
                del self._pending[period]
                self._compare(period, pair[0], pair[1])
                for old in [p for p in self._pending if p < period]:   # its partner never came
                    del self._pending[old]
        return handle

    def _compare(self, period: int, odom: np.ndarray, truth: np.ndarray) -> None:
        from omniguide_core.platform.kinematics import wrap_angle
        steps = self.steps
        steps["max_drift_m"] = max(steps["max_drift_m"], float(np.hypot(*(odom[:2] - truth[:2]))))
        self._record_error("odometry", period, odom, truth)
        if self._last_pair is not None:
            last_period, last_odom, last_truth = self._last_pair
            odom_step = float(np.hypot(*(odom[:2] - last_odom[:2])))
            truth_step = float(np.hypot(*(truth[:2] - last_truth[:2])))
            mismatch = abs(odom_step - truth_step)
            heading = abs(wrap_angle(wrap_angle(odom[2] - last_odom[2]) - wrap_angle(truth[2] - last_truth[2])))
            stamp = period / self.rate_hz
            steps["compared"] += 1
            steps["odom_path_m"] += odom_step
            steps["truth_path_m"] += truth_step
            steps["max_span_periods"] = max(steps["max_span_periods"], period - last_period)
            steps["jumps"] += mismatch > JUMP_M
            if mismatch > steps["max_mismatch_m"]:
                steps["max_mismatch_m"], steps["at_s"] = mismatch, stamp
            if heading > steps["max_heading_mismatch_rad"]:
                steps["max_heading_mismatch_rad"], steps["heading_at_s"] = heading, stamp
        self._last_pair = (period, odom, truth)

    # -- the controller
    def _controller_state(self, msg, period: int, stamp: float) -> None:
        values = dict(zip(msg.name, msg.position))
        beta = values.get("beta_hat")
        if beta is not None and math.isfinite(beta):
            self.beta["samples"] += 1
            self.beta["min"] = min(self.beta["min"], beta)
            self.beta["max"] = max(self.beta["max"], beta)
            self.beta["saturated"] += values.get("saturated", 0.0) > 0.5
        for key in ("missed_periods", "rejected_feedback"):
            if key in values:
                self.controller_counters[key] = values[key]

    # -- the EKF
    def _filtered(self, msg, period: int, stamp: float) -> None:
        from omniguide_ros.convert import RejectedMessage, checked_pose
        covariance = msg.pose.covariance
        self.filtered.extend((stamp, math.sqrt(max(covariance[0], covariance[7], 0.0)),
                              math.sqrt(max(covariance[35], 0.0))))
        try:
            pose = checked_pose(msg.pose.pose, "fused")
        except RejectedMessage:
            self.rejected_poses += 1
            return
        truth = self._truth_at.get(period)
        if truth is None:     # the truth of this period is still on its way
            self._fused_waiting[period] = pose
            _forget_before(self._fused_waiting, period - PAIRING_HORIZON * self.decimation)
        else:
            self._record_error("fused", period, pose, truth)

    def _truth_arrived(self, period: int, truth: np.ndarray) -> None:
        self._truth_at[period] = truth
        _forget_before(self._truth_at, period - PAIRING_HORIZON * self.decimation)
        fused = self._fused_waiting.pop(period, None)
        if fused is not None:
            self._record_error("fused", period, fused, truth)

    def _record_error(self, name: str, period: int, pose: np.ndarray, truth: np.ndarray) -> None:
        from omniguide_core.platform.kinematics import wrap_angle
        self.errors[name].extend((period / self.rate_hz, float(np.hypot(*(pose[:2] - truth[:2]))),
                                  abs(wrap_angle(float(pose[2] - truth[2])))))

    def _initial_pose(self, msg) -> None:
        self.initial_pose_stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    # -- figures
    def results(self) -> dict:
        first, last = self.first_last["wheel_states"]
        return {"decimation": self.decimation, "window_s": self.decimation / self.rate_hz,
                "sim_span_s": None if first is None else [first / self.rate_hz, last / self.rate_hz],
                "kept_periods": dict(self.kept), "lost_by_probe": self._lost(), "qep": self._qep(),
                "odometry": self._odometry(), "beta_hat": self._beta(), "covariance": self._covariance(),
                "error_vs_truth": self._error_vs_truth(),
                "controller": dict(self.controller_counters)}

    def _lost(self) -> dict:
        """Kept periods the probe should have had (first to last, every DECIMATION) but did not."""
        lost = {}
        for name, (first, last) in self.first_last.items():
            if first is not None:
                lost[name] = (last - first) // self.decimation + 1 - self.kept[name]
        return lost

    def _qep(self) -> dict:
        if self.travel_counts is None:
            return {"wheels": {}}
        wheels = {name: {"travel_counts": int(travel), "wraps_by_travel": round(float(travel) / self.modulus, 2),
                         "register_wraps": int(wraps)}
                  for name, travel, wraps in zip(self.wheel_names, self.travel_counts, self.register_wraps)}
        return {"counts_per_wheel_rev": self.counts_per_rev, "register_bits": int(math.log2(self.modulus)),
                "wheels": wheels}

    def _odometry(self) -> dict:
        steps = dict(self.steps)
        for key in ("max_mismatch_m", "max_heading_mismatch_rad", "truth_path_m", "odom_path_m", "max_drift_m"):
            steps[key] = round(steps[key], 6)
        if self._last_pair is not None:
            steps["final_drift_m"] = round(float(np.hypot(*(self._last_pair[1][:2] - self._last_pair[2][:2]))), 4)
        steps["jump_threshold_m"] = JUMP_M
        steps["rejected_poses"] = self.rejected_poses
        return steps

    def _beta(self) -> dict:
        band = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.band.items()}
        if not self.beta["samples"]:
            return {"samples": 0, **band}
        low, high = self.beta["min"], self.beta["max"]
        nominal = self.band["beta_nominal"]
        return {"samples": self.beta["samples"], "min": round(low, 6), "max": round(high, 6),
                "min_ratio": round(low / nominal, 4), "max_ratio": round(high / nominal, 4),
                "inside_band": bool(self.band["low"] <= low and high <= self.band["high"]),
                "inside_stable_band": bool(self.band["low"] <= low and high <= self.band["stable_high"]),
                "saturated_fraction": round(self.beta["saturated"] / self.beta["samples"], 4), **band}

    def _covariance(self) -> dict:
        data = np.frombuffer(self.filtered, dtype=float).reshape(-1, 3) if len(self.filtered) else np.zeros((0, 3))
        result: dict = {"initial_pose_stamps_s": [round(t, 3) for t in self.initial_pose_stamps],
                        "cap_m": self.ekf_cap_m, "samples": int(len(data))}
        if not self.initial_pose_stamps or not len(data):
            result["not_measured"] = ("no /odometry/filtered (no EKF in this run)" if not len(data) else
                                      "no /localization/initial_pose: the EKF never initialized")
            return result
        after = data[data[:, 0] >= self.initial_pose_stamps[0]]
        if len(after) < 2:
            result["not_measured"] = "fewer than 2 filtered poses after the initialization"
            return result
        t0, t1 = float(after[0, 0]), float(after[-1, 0])
        edge = EDGE_FRACTION * (t1 - t0)
        first, last = after[after[:, 0] <= t0 + edge], after[after[:, 0] >= t1 - edge]
        peak = int(np.argmax(after[:, 1]))
        result.update({"samples_after_init": int(len(after)), "after_init_s": [round(t0, 2), round(t1, 2)],
                       "max_position_std_m": round(float(after[peak, 1]), 5), "at_s": round(float(after[peak, 0]), 2),
                       "max_heading_std_rad": round(float(after[:, 2].max()), 5),
                       "first_10pct": _window_stats(first), "last_10pct": _window_stats(last)})
        first_mean = result["first_10pct"]["mean_m"]
        result["last_to_first_mean"] = round(result["last_10pct"]["mean_m"] / first_mean, 3) if first_mean > 0 else None
        return result


    def _error_vs_truth(self) -> dict:
        """Fused and odometry error against the truth, first and last 10 % of the time after the
        initialization (after the first kept period when there is none)."""
        result: dict = {}
        for name, values in self.errors.items():
            data = np.frombuffer(values, dtype=float).reshape(-1, 3) if len(values) else np.zeros((0, 3))
            if self.initial_pose_stamps:
                data = data[data[:, 0] >= self.initial_pose_stamps[0]]
            if len(data) < 2:
                result[name] = {"samples": int(len(data)), "not_measured": f"fewer than 2 {name} poses paired with the truth"}
                continue
            t0, t1 = float(data[0, 0]), float(data[-1, 0])
            edge = EDGE_FRACTION * (t1 - t0)
            result[name] = {"samples": int(len(data)), "span_s": [round(t0, 2), round(t1, 2)],
                            "all": _error_stats(data), "first_10pct": _error_stats(data[data[:, 0] <= t0 + edge]),
                            "last_10pct": _error_stats(data[data[:, 0] >= t1 - edge])}
        fused, odometry = result.get("fused", {}), result.get("odometry", {})
        if "last_10pct" in fused:
            first = fused["first_10pct"]["rms_m"]
            fused["last_to_first_rms"] = round(fused["last_10pct"]["rms_m"] / first, 3) if first > 0 else None
            if "last_10pct" in odometry and fused["last_10pct"]["rms_m"] > 0:
                result["odometry_to_fused_last_10pct_rms"] = round(
                    odometry["last_10pct"]["rms_m"] / fused["last_10pct"]["rms_m"], 3)
        return result


def _forget_before(waiting: dict, period: int) -> None:
    """Drop the entries of periods before ``period`` (their partner never came)."""
    if len(waiting) > 2 * PAIRING_HORIZON:
        for old in [p for p in waiting if p < period]:
            del waiting[old]


def _error_stats(rows: np.ndarray) -> dict:
    """rms, mean and max of the position error [m] and the heading rms [deg] of (stamp, position, heading) rows."""
    return {"samples": int(len(rows)), "rms_m": round(float(np.sqrt(np.mean(rows[:, 1] ** 2))), 5),
            "mean_m": round(float(rows[:, 1].mean()), 5), "max_m": round(float(rows[:, 1].max()), 5),
            "heading_rms_deg": round(math.degrees(float(np.sqrt(np.mean(rows[:, 2] ** 2)))), 3)}


def header_stamp_s(raw: bytes) -> float:
    """The header stamp [s] of a serialized message whose first field is a std_msgs/Header, read
    from its CDR bytes: 4 bytes of encapsulation (the second one's low bit set = little endian),
    then int32 sec and uint32 nanosec."""
    sec, nanosec = struct.unpack_from("<iI" if raw[1] & 1 else ">iI", raw, 4)
    return sec + nanosec * 1e-9


def _window_stats(rows: np.ndarray) -> dict:
    return {"samples": int(len(rows)), "mean_m": round(float(rows[:, 1].mean()), 5),
            "max_m": round(float(rows[:, 1].max()), 5)}


# ------------------------------------------------------------------------------ the run

def main() -> None:
    args = common.arguments(__doc__.splitlines()[0], extra=options)
    began, started = time.monotonic(), common.now_iso()
    out = Path(args.json).parent / "long_run_runs" if args.json else Path("/tmp/omniguide_bench/long_run_runs")
    if _graph.finished_as_skipped("long_run", args, began, started):
        return
    duration = args.duration if args.duration is not None else (QUICK_DURATION_S if args.quick else DEFAULT_DURATION_S)
    overrides, laps, lap_s = tour_overrides(duration)
    overrides.append(f"controller.feedback={args.feedback}")
    overrides += args.set
    wall_limit = (args.budget_s - STARTUP_RESERVE_S) if args.budget_s is not None \
        else WALL_PER_SIM_S * duration + STARTUP_RESERVE_S
    print(f"[bench] long_run: {duration:g} s of {SCENARIO} ({laps} laps of {lap_s:.1f} s), feedback {args.feedback}, "
          f"lockstep, wall limit {wall_limit:.0f} s", flush=True)
    run = _graph.run(SCENARIO, overrides, out, "lockstep", wall_limit_s=wall_limit, probe=False,
                     cpu_sample_s=_graph.RSS_SAMPLE_S, rss_sample_s=_graph.RSS_SAMPLE_S,
                     observe=lambda node, params: TourProbe(node, params))
    observed = run.pop("observed")
    run["overrides"] = [o if not o.startswith("trajectory.stops=") else f"trajectory.stops=<museum_tour's stops x {laps}>"
                        for o in run["overrides"]]
    results = {"scenario": SCENARIO, "feedback": args.feedback, "target_duration_s": DEFAULT_DURATION_S,
               "requested_duration_s": duration, "laps": laps, "lap_s": round(lap_s, 2),
               "simulated_s": _simulated_s(observed), "run": run, **observed}
    results["real_time_factor"] = (round(results["simulated_s"] / run["run_wall_s"], 3)
                                   if results["simulated_s"] and run.get("run_wall_s") else None)
    common.finish("long_run", args, began, started, results, summary(results))


def _simulated_s(observed: dict) -> float | None:
    """Simulated seconds the run reached: its last kept wheel-state period."""
    span = observed["sim_span_s"]
    return None if span is None else round(span[1], 1)


def run_length(r: dict) -> str:
    """How long the tour ran, and plainly whether that is short of the target."""
    init_s = r["run"]["sim_duration_s"] - r["run"]["duration_s"]
    simulated = r["simulated_s"] or 0.0
    toured = max(0.0, simulated - init_s)
    text = (f"{toured / 60:.0f} min of touring ({toured:.0f} s; {simulated:.0f} s simulated with the ZigBee "
            f"initialization)")
    if r["run"].get("timed_out"):
        text += f", stopped at its wall limit short of the {r['requested_duration_s']:g} s asked for"
    if toured < r["target_duration_s"] - 1.0:
        text += f", NOT the {r['target_duration_s'] / 3600:g} h ({r['target_duration_s']:g} s) the benchmark is for"
    return text


def summary(r: dict) -> str:
    wheels = r["qep"]["wheels"].values()
    rolls = "/".join(f"{w['register_wraps']}" for w in wheels) or "none"
    ranges = "/".join(f"{w['wraps_by_travel']:.1f}" for w in wheels) or "none"
    odometry, beta, cov = r["odometry"], r["beta_hat"], r["covariance"]
    rss = r["run"].get("rss", {})
    growth = max(((v.get("mib_per_sim_hour") or 0.0, n) for n, v in rss.items()), default=(None, None))
    text = (f"{run_length(r)}; RTF {r['real_time_factor']}: QEP register roll-overs per "
            f"wheel {rolls} (travel {ranges} x 2^18 counts); "
            f"odometry step mismatch max {odometry['max_mismatch_m'] * 1000:.2f} mm ({odometry['jumps']} jumps); "
            f"beta_hat {beta.get('min_ratio')}-{beta.get('max_ratio')} x nominal (band {beta['beta_band'][0]:g}-"
            f"{beta['beta_band'][1]:g})")
    if "max_position_std_m" in cov:
        text += (f"; EKF position std max {cov['max_position_std_m'] * 100:.1f} cm, mean last 10 % "
                 f"{cov['last_10pct']['mean_m'] * 100:.1f} vs first 10 % {cov['first_10pct']['mean_m'] * 100:.1f} cm")
    else:
        text += f"; covariance not measured ({cov.get('not_measured')})"
    errors = r.get("error_vs_truth", {})
    if "last_10pct" in errors.get("fused", {}) and "last_10pct" in errors.get("odometry", {}):
        fused, odom = errors["fused"], errors["odometry"]
        text += (f"; fused error rms first / last 10 % {fused['first_10pct']['rms_m'] * 100:.1f} / "
                 f"{fused['last_10pct']['rms_m'] * 100:.1f} cm, odometry {odom['first_10pct']['rms_m'] * 100:.1f} / "
                 f"{odom['last_10pct']['rms_m'] * 100:.1f} cm")
    if growth[1] is not None:
        text += f"; RSS growth max {growth[0]:+.1f} MiB per simulated hour ({growth[1]})"
    return text


# ------------------------------------------------------------------------------ Markdown

def render(document: dict) -> str:
    r = document["results"]
    if "skipped" in r:
        return f"Not measured: {r['skipped']}."
    run = r["run"]
    lines = [
        f"**This run: {run_length(r)}** (`--duration {r['requested_duration_s']:g}`).",
        "",
        f"{r['scenario']} lap after lap ({r['laps']} laps of {r['lap_s']:g} s planned), feedback {r['feedback']} "
        f"(`--feedback`, default fused: odom or truth start no EKF), lockstep, no bag; the ZigBee initialization "
        f"before the tour adds {run['sim_duration_s'] - run['duration_s']:.1f} s. Wall {run.get('run_wall_s')} s, "
        f"real-time factor {r['real_time_factor']}" + (", **stopped at its wall limit**" if run.get("timed_out") else "")
        + f". The probe kept one period in {r['decimation']} ({r['window_s']:g} s windows); periods it lost: "
        + ", ".join(f"{k} {v}" for k, v in r["lost_by_probe"].items()) + ".",
        "",
    ]
    lines += (_render_qep(r) + _render_odometry(r) + _render_beta(r) + _render_covariance(r) + _render_errors(r)
              + _render_memory(run))
    return "\n".join(lines)


def _render_qep(r: dict) -> list[str]:
    q = r["qep"]
    rows = [[name, w["travel_counts"], w["wraps_by_travel"], w["register_wraps"]] for name, w in q["wheels"].items()]
    return ["QEP counters (18-bit, " f"{q.get('counts_per_wheel_rev')} counts per wheel revolution):", "",
            common.table(["wheel", "counts travelled", "travel / 2^18", "register roll-overs"], rows), "",
            "Roll-overs count every crossing of a multiple of 2^18 seen in the kept periods, back and forth at rest "
            "on a boundary included; travel / 2^18 is how many full counter ranges the wheel turned through.", ""]


def _render_odometry(r: dict) -> list[str]:
    o = r["odometry"]
    return [f"Odometry against the truth over {o['compared']} windows of {r['window_s']:g} s: the planar step differs "
            f"by at most {o['max_mismatch_m'] * 1000:.3f} mm (at {o['at_s']} s), the heading step by at most "
            f"{math.degrees(o['max_heading_mismatch_rad']):.3f} deg; {o['jumps']} windows off by more than "
            f"{o['jump_threshold_m'] * 100:g} cm (a jump). Path {o['truth_path_m']:.1f} m (truth) vs "
            f"{o['odom_path_m']:.1f} m (odom); dead-reckoning drift {o.get('final_drift_m')} m at the end, "
            f"{o['max_drift_m']:.3f} m at most.", ""]


def _render_beta(r: dict) -> list[str]:
    b = r["beta_hat"]
    if not b["samples"]:
        return ["beta_hat: no /controller/state received.", ""]
    return [f"beta_hat over {b['samples']} kept periods: {b['min']:.6g} to {b['max']:.6g} = {b['min_ratio']} to "
            f"{b['max_ratio']} x nominal r/k ({b['beta_nominal']:.6g}); band {b['beta_band'][0]:g}-{b['beta_band'][1]:g} "
            f"x nominal = [{b['low']:.6g}, {b['high']:.6g}], cut at the stability edge {b['stable_high']:.6g}: "
            + ("inside" if b["inside_stable_band"] else "**OUTSIDE**")
            + f". Saturated in {100 * b['saturated_fraction']:.2f} % of the kept periods.", ""]


def _render_covariance(r: dict) -> list[str]:
    c = r["covariance"]
    if "not_measured" in c:
        return [f"/odometry/filtered covariance: **not measured**: {c['not_measured']}.", ""]
    return [f"/odometry/filtered after the initialization (at {c['initial_pose_stamps_s'][0]:g} s; "
            f"{len(c['initial_pose_stamps_s'])} initial pose(s)), {c['samples_after_init']} kept periods: position std "
            f"max {c['max_position_std_m'] * 100:.2f} cm (at {c['at_s']:g} s; the EKF caps it at {c['cap_m']:g} m), "
            f"heading std max {math.degrees(c['max_heading_std_rad']):.2f} deg.", "",
            common.table(["window", "kept periods", "mean position std [cm]", "max [cm]"],
                         [["first 10 %", c["first_10pct"]["samples"], 100 * c["first_10pct"]["mean_m"],
                           100 * c["first_10pct"]["max_m"]],
                          ["last 10 %", c["last_10pct"]["samples"], 100 * c["last_10pct"]["mean_m"],
                           100 * c["last_10pct"]["max_m"]]]), ""]


def _render_errors(r: dict) -> list[str]:
    e = r.get("error_vs_truth")
    if e is None:     # older runs' JSON
        return []
    rows = []
    for name in ("fused", "odometry"):
        v = e.get(name, {})
        if "not_measured" in v or not v:
            rows.append([name, "not measured", "", "", ""])
            continue
        for window in ("first_10pct", "last_10pct", "all"):
            w = v[window]
            rows.append([name, window.replace("_10pct", " 10 %"), 100 * w["rms_m"], 100 * w["max_m"], w["heading_rms_deg"]])
    fused = e.get("fused", {})
    text = ["Error against the ground truth after the initialization, per kept period:", "",
            common.table(["pose", "window", "position rms [cm]", "max [cm]", "heading rms [deg]"], rows), ""]
    if fused.get("last_to_first_rms") is not None:
        text += [f"Fused last 10 % / first 10 % rms x{fused['last_to_first_rms']:g} (bounded: <= "
                 f"x{ERROR_GROWTH_LIMIT:g}); odometry / fused over the last 10 %: "
                 f"x{e.get('odometry_to_fused_last_10pct_rms')}.", ""]
    return text


def _render_memory(run: dict) -> list[str]:
    rss = run.get("rss", {})
    rows = [[name, v.get("first_mib"), v.get("start_mib"), v.get("end_mib"), v.get("peak_mib"),
             v.get("mib_per_sim_hour"), v.get("mib_per_wall_hour")] for name, v in rss.items()]
    cpu = run.get("cpu", {})
    return [f"Resident memory (VmRSS, every {_graph.RSS_SAMPLE_S:g} s of wall time; 'start' = {_graph.RSS_SETTLE_S:g} s "
            "after the start; growth = least-squares slope from then on):", "",
            common.table(["process", "first [MiB]", "start [MiB]", "end [MiB]", "peak [MiB]", "MiB / sim hour",
                          "MiB / wall hour"], rows), "",
            "CPU over the run [% of a core]: " + ", ".join(f"{n} {u.get('cpu_percent')}" for n, u in cpu.items()) + "."]


def behind(document: dict) -> list[str]:
    r = document["results"]
    if "skipped" in r:
        return [f"not measured: {r['skipped']}"]
    items = []
    if "NOT the" in run_length(r):
        items.append(f"not measured: the {r['target_duration_s'] / 3600:g} h tour: this result is {run_length(r)}")
    if r["run"].get("timed_out"):
        items.append(f"the run stopped at its wall limit after {r['run'].get('run_wall_s')} s")
    o, b, c = r["odometry"], r["beta_hat"], r["covariance"]
    if o["jumps"]:
        items.append(f"odometry jumped: {o['jumps']} windows where /odom's step differs from the truth's by more than "
                     f"{o['jump_threshold_m'] * 100:g} cm (max {o['max_mismatch_m']:.3f} m at {o['at_s']} s)")
    if b["samples"] and not b["inside_stable_band"]:
        items.append(f"beta_hat left its band: {b['min_ratio']}-{b['max_ratio']} x nominal")
    if "not_measured" in c:
        items.append(f"not measured: the EKF covariance: {c['not_measured']}")
    elif c["last_to_first_mean"] is not None and c["last_to_first_mean"] > COVARIANCE_GROWTH_LIMIT:
        items.append(f"the EKF position std grew: last 10 % mean {c['last_10pct']['mean_m'] * 100:.1f} cm against "
                     f"{c['first_10pct']['mean_m'] * 100:.1f} cm in the first 10 %")
    items += _errors_behind(r.get("error_vs_truth"))
    for name, v in r["run"].get("rss", {}).items():
        growth = v.get("mib_per_sim_hour")
        if growth is not None and growth > RSS_FLAT_MIB_PER_HOUR:
            items.append(f"{name}'s memory grows {growth:.1f} MiB per simulated hour ({v['start_mib']} -> "
                         f"{v['end_mib']} MiB)")
    return items


def _errors_behind(e: dict | None) -> list[str]:
    if e is None:
        return ["not measured: the error against the ground truth (a run before the benchmark measured it)"]
    fused = e.get("fused", {})
    if "last_to_first_rms" not in fused:
        return [f"not measured: the fused error against the ground truth ({fused.get('not_measured', 'no EKF')})"]
    items = []
    if fused["last_to_first_rms"] is not None and fused["last_to_first_rms"] > ERROR_GROWTH_LIMIT:
        items.append(f"the fused error grew: last 10 % rms {fused['last_10pct']['rms_m'] * 100:.1f} cm against "
                     f"{fused['first_10pct']['rms_m'] * 100:.1f} cm in the first 10 %")
    gain = e.get("odometry_to_fused_last_10pct_rms")
    if gain is not None and gain < FUSED_GAIN_MIN:
        items.append(f"fused only x{gain:g} better than odometry alone over the last 10 % (issue 14 asks x{FUSED_GAIN_MIN:g})")
    return items


if __name__ == "__main__":
    main()

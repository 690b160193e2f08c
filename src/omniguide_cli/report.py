"""Metrics and pictures of a graph run, recomputed from its bag alone.

The live run writes its metrics through this very function, so ``./omniguide report DIR/bag``
gives the same metrics.json as the run did. The bag directory also holds ``omniguide_run.json``
(the resolved scenario and the wall-clock facts of the run), which a bag cannot know by itself.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from omniguide_core.evaluation.metrics import build_metrics, initialization_errors, stamp_gaps, write_metrics_json
from omniguide_core.evaluation.plots import write_all_plots
from omniguide_core.evaluation.run_record import RunRecord, align_to

RUN_INFO_FILE = "omniguide_run.json"
FEEDBACK_TOPICS = {"odom": "/odom", "fused": "/odometry/filtered", "truth": "/sim/ground_truth"}
STATE_TOPIC = "/controller/state"
FIX_TOPIC = "/zigbee/pose"
INITIAL_POSE_TOPIC = "/localization/initial_pose"


def _stamp(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _pose_series(messages: list) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, poses (n,3)) of nav_msgs/Odometry or PoseWithCovarianceStamped messages."""
    if not messages:
        return np.zeros(0), np.zeros((0, 3))
    t = np.array([_stamp(m) for _, m in messages])
    poses = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, _yaw(m.pose.pose.orientation)]
                      for _, m in messages])
    return _sorted_unique(t, poses)


def _sorted_unique(t: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop repeated stamps (simulator resends) keeping the first, in stamp order."""
    order = np.argsort(t, kind="stable")
    t, values = t[order], values[order]
    keep = np.concatenate([[True], np.diff(t) > 0]) if t.size else np.zeros(0, bool)
    return t[keep], values[keep]


def record_from_messages(topics: dict[str, list], feedback: str) -> RunRecord:
    """Time-align the recorded topics on the controller's periods (its /controller/state stamps)."""
    state_msgs = topics.get(STATE_TOPIC, [])
    if not state_msgs:
        raise ValueError(f"the bag has no {STATE_TOPIC} messages: did the controller run?")
    names = list(state_msgs[0][1].name)
    t_state = np.array([_stamp(m) for _, m in state_msgs])
    state = np.array([np.asarray(m.position, dtype=float) for _, m in state_msgs])
    t, state = _sorted_unique(t_state, state)

    def aligned(topic: str) -> np.ndarray | None:
        t_src, poses = _pose_series(topics.get(topic, []))
        return align_to(t, t_src, poses) if t_src.size else None

    truth = aligned("/sim/ground_truth")
    reference = aligned("/controller/reference")
    feedback_pose = aligned(FEEDBACK_TOPICS[feedback])
    cmd = topics.get("/wheel_cmd", [])
    t_cmd, volts = _sorted_unique(np.array([_stamp(m) for _, m in cmd]),
                                  np.array([np.asarray(m.effort, dtype=float) for _, m in cmd]).reshape(-1, 4))
    voltage = align_to(t, t_cmd, volts)
    if truth is None or reference is None or feedback_pose is None:
        raise ValueError("the bag lacks ground truth, reference or feedback poses")
    odom = aligned("/odom")
    fused = aligned("/odometry/filtered")
    fixes: dict[str, np.ndarray] = {}
    t_fix, fix_poses = _pose_series(topics.get(FIX_TOPIC, []))
    if t_fix.size:
        t_truth, truth_poses = _pose_series(topics["/sim/ground_truth"])
        fixes = {"zigbee_fix_t": t_fix, "zigbee_fix_xy": fix_poses[:, :2],
                 "zigbee_truth_xy": align_to(t_fix, t_truth, truth_poses)[:, :2]}
    return RunRecord(
        t=t, truth_pose=truth, reference_pose=reference, feedback_pose=feedback_pose,
        voltage=np.nan_to_num(voltage), saturated=state[:, names.index("saturated")] > 0.5,
        beta_hat=state[:, names.index("beta_hat")],
        odom_pose=odom,
        fused_pose=fused, **fixes)


def initialization_from_messages(topics: dict[str, list]) -> dict[str, float] | None:
    """init_time_s, init_error_cm, init_heading_error_deg of the run's (last) initial pose, if any."""
    t_init, poses = _pose_series(topics.get(INITIAL_POSE_TOPIC, []))
    if not t_init.size:
        return None
    t_truth, truth_poses = _pose_series(topics["/sim/ground_truth"])
    return initialization_errors(float(t_init[-1]), poses[-1], t_truth, truth_poses)


def report_from_bag(bag_dir: Path, out: Path, scenario=None, run_info: dict | None = None) -> tuple[dict, list[Path]]:
    """metrics.json and pictures in ``out`` from the bag in ``bag_dir``."""
    bag_dir, out = Path(bag_dir), Path(out)
    if scenario is not None:
        from omniguide_core.scenario.schema import scenario_to_dict
        info = {"scenario": scenario_to_dict(scenario), "run": run_info or {}}
        (bag_dir / RUN_INFO_FILE).write_text(json.dumps(info, indent=2, sort_keys=True, default=str))
    else:
        info = read_run_info(bag_dir)
    messages = robot_topics(bag_dir, info)
    record = record_from_messages(messages, _feedback_of(info))
    recording = recording_summary(bag_dir, simulator_counts(messages))
    rate_hz = info["scenario"].get("controller", {}).get("rate_hz")
    recording["stamp_gaps"] = per_period_gaps(messages, 1.0 / float(rate_hz)) if rate_hz else {}
    return _write_outputs(record, info["scenario"], info["run"], out, initialization_from_messages(messages),
                          recording)


SIMULATOR_STATUS = "omniguide_sim: simulator"


def simulator_counts(topics: dict[str, list]) -> dict[str, float] | None:
    """The simulator's own counters (periods stepped, missed, held for the recorder...) from its
    last /diagnostics in the bag: what the loop did, whatever the recording lost."""
    last = None
    for _, msg in topics.get("/diagnostics", []):
        for status in msg.status:
            if status.name == SIMULATOR_STATUS:
                last = status
    if last is None:
        return None
    counts = {}
    for kv in last.values:
        try:
            counts[kv.key] = float(kv.value)
        except ValueError:
            pass
    return counts


# Streams with one message a control period once they start: a gap in one is a period its
# publisher never sent (or the link never carried), not a slow loop.
PER_PERIOD_TOPICS = ("/sim/ground_truth", "/wheel_states", "/odom", "/wheel_cmd", "/controller/state",
                     "/odometry/filtered")


def per_period_gaps(topics: dict[str, list], period_s: float) -> dict[str, dict]:
    """topic -> its stamp_gaps, for the per-period topics the bag holds that have any."""
    gaps = {}
    for topic in PER_PERIOD_TOPICS:
        stamps = [_stamp(msg) for _, msg in topics.get(topic, [])]
        found = stamp_gaps(np.array(stamps), period_s) if len(stamps) > 1 else None
        if found is not None:
            gaps[topic] = found
    return gaps


def recording_summary(bag_dir: Path, simulator: dict[str, float] | None) -> dict[str, Any]:
    """What the recorder wrote and lost (its recording.json), and the simulator's counts."""
    from .bag.record import RECORDING_FILE
    path = Path(bag_dir) / RECORDING_FILE
    summary: dict[str, Any] = {"simulator": simulator}
    if not path.exists():
        summary.update(lost_messages=None, lost_by_topic={}, uncounted_topics=[])
        return summary
    recording = json.loads(path.read_text())
    summary.update(lost_messages=recording["lost_messages"],
                   lost_by_topic={t: s["lost"] for t, s in recording["topics"].items() if s["lost"]},
                   uncounted_topics=recording["uncounted_topics"])
    return summary


def read_run_info(bag_dir: Path) -> dict:
    """The bag's ``omniguide_run.json``: the resolved scenario and the run's wall-clock facts."""
    info_path = Path(bag_dir) / RUN_INFO_FILE
    if not info_path.exists():
        raise FileNotFoundError(f"{info_path} not found: a bag recorded by './omniguide scenario run' has it")
    return json.loads(info_path.read_text())


def record_from_bag(bag_dir: Path, info: dict | None = None) -> RunRecord:
    """The RunRecord of a recorded run, on the feedback its scenario used."""
    info = read_run_info(bag_dir) if info is None else info
    return record_from_messages(robot_topics(bag_dir, info), _feedback_of(info))


def robot_topics(bag_dir: Path, info: dict) -> dict[str, list]:
    """The bag's messages by topic, as one robot's graph names them: a fleet robot's bag
    (run info ``namespace`` '/robot_1') holds /robot_1/odom, read here as /odom; the shared
    reader network (/zigbee/rssi) keeps its name."""
    from .bag import read_messages
    messages = read_messages(Path(bag_dir), None)
    prefix = info.get("run", {}).get("namespace", "").rstrip("/")
    if not prefix:
        return messages
    return {(topic[len(prefix):] if topic.startswith(prefix + "/") else topic): value
            for topic, value in messages.items()}


def _feedback_of(info: dict) -> str:
    return info["scenario"].get("controller", {}).get("feedback", "odom")


def _write_outputs(record: RunRecord, sc: dict, run: dict, out: Path,
                   initialization: dict[str, float] | None = None,
                   recording: dict[str, Any] | None = None) -> tuple[dict, list[Path]]:
    from omniguide_core.evaluation.runner import scenario_info as describe
    from omniguide_core.platform.params import RobotParams
    from omniguide_core.scenario.schema import scenario_from_dict
    scenario = scenario_from_dict(sc)
    nominal = RobotParams()
    true_params = scenario.robot_params_true(nominal)
    scenario_info = describe(scenario, nominal)
    metrics, warnings = run_metrics(record, scenario_info, run, initialization)
    if run.get("hosts"):
        metrics["hosts"] = run["hosts"]   # where the nodes ran, and what crossed the network
    if recording is not None:
        warnings += honest_counts(metrics, recording)
    if warnings:
        metrics["warnings"] = warnings
    out.mkdir(parents=True, exist_ok=True)
    write_metrics_json(out / "metrics.json", metrics)
    files = write_all_plots(record, out, scenario.name, transient_s=scenario.transient_s,
                            beta_true=true_params.beta,
                            voltage_limit=scenario.controller.voltage_limit if scenario.controller.saturation else None)
    return metrics, [out / "metrics.json", *files]


def run_metrics(record: RunRecord, scenario_info: dict, run: dict,
                initialization: dict[str, float] | None = None) -> tuple[dict, list[str]]:
    """build_metrics for a recorded run whose wall time or mode the bag may not hold
    (omniguide_run.json missing a key, or an older bag): those come out as None (wall_s, rtf) and
    "unknown" (mode), with a warning each, never as a made-up figure. Returns (metrics, warnings)."""
    wall_s = run.get("wall_s")
    known_wall = isinstance(wall_s, (int, float)) and not isinstance(wall_s, bool) and math.isfinite(wall_s) \
        and wall_s > 0
    mode = run.get("mode") or "unknown"
    # build_metrics wants a wall time > 0: a stand-in, replaced by None below before anyone reads it.
    run_info = {"wall_s": float(wall_s) if known_wall else 1.0, "mode": mode}
    metrics = build_metrics(record, scenario_info, run_info, localization_init=initialization)
    warnings = []
    if not known_wall:
        metrics["run"]["wall_s"] = metrics["run"]["rtf"] = None
        warnings.append(f"the run's wall time is not in the bag (omniguide_run.json: {wall_s!r}): rtf unknown")
    if mode == "unknown":
        warnings.append("the run's mode is not in the bag (omniguide_run.json): unknown")
    if "unknown_because" in metrics["tracking"]:
        warnings.append(f"tracking unknown: {metrics['tracking']['unknown_because']}"
                        + _initialization_note(initialization))
    return metrics, warnings


def _initialization_note(initialization: dict[str, float] | None) -> str:
    """Where a fused run's scenario time went, when its pose initialization took it."""
    init_s = (initialization or {}).get("init_time_s")
    return f"; the pose initialization ended at {init_s:g} s of sim time" if init_s is not None else ""


def honest_counts(metrics: dict, recording: dict[str, Any]) -> list[str]:
    """Tell recorded gaps from missed periods (in place); the warnings a reader must see.

    control.missed_periods becomes the simulator's own count where the bag holds it (periods it
    stepped without that period's command: lockstep timeouts plus realtime late voltages), and the gaps
    in /controller/state's stamps are kept as control.recorded_gap_periods. A bag that lost
    messages gives no achieved rate: the gaps would read as a slow loop."""
    control = metrics["control"]
    control["recorded_gap_periods"] = control["missed_periods"]
    simulator = recording.get("simulator")
    if simulator is not None and "missed_periods" in simulator:
        control["missed_periods"] = int(simulator["missed_periods"] + simulator.get("late_voltage_periods", 0))
        control["missed_periods_source"] = "simulator"
        control["simulator_periods"] = int(simulator.get("periods", 0))
    else:
        control["missed_periods_source"] = "bag stamps"
    metrics["bag"] = {k: recording[k] for k in ("lost_messages", "lost_by_topic", "uncounted_topics")}
    metrics["bag"]["stamp_gaps"] = recording.get("stamp_gaps", {})
    warnings = [f"{topic} lacks {gaps['missing_periods']} periods in {gaps['gaps']} gap(s), the longest "
                f"{max(b - a for a, b in gaps['spans_s']):.2f} s (from {max(gaps['spans_s'], key=lambda s: s[1] - s[0])[0]:.2f} s): "
                "never sent, or lost before the recorder"
                for topic, gaps in metrics["bag"]["stamp_gaps"].items()]
    lost = recording["lost_messages"]
    if lost is None:
        warnings.append("the bag does not say what its recorder lost (no recording.json)")
    elif lost:
        control["achieved_rate_hz"] = None
        warnings.append(f"the recorder lost {lost} messages ({', '.join(f'{t}: {n}' for t, n in sorted(recording['lost_by_topic'].items()))}): "
                        "figures are over the recorded samples only, and no achieved rate is computed from them")
    if control["recorded_gap_periods"] > control["missed_periods"] and not lost:
        warnings.append(f"/controller/state has {control['recorded_gap_periods']} gap periods the simulator did not miss")
    return warnings


def _fmt(value) -> str:
    """Numbers for people: 4 significant digits; a figure nobody measured (None) is "unknown"."""
    if value is None:
        return "unknown"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def print_summary(metrics: dict, files: list[Path], out: Path) -> None:
    tracking = metrics.get("tracking", {})
    control = metrics.get("control", {})
    run = metrics.get("run", {})
    scenario = metrics.get("scenario", {})
    print(f"scenario {scenario.get('name')} ({scenario.get('controller')}, feedback {scenario.get('feedback')}, "
          f"mode {_fmt(run.get('mode'))})")
    print(f"  tracking vs ground truth: mean {_fmt(tracking.get('mean_cm'))} cm, std {_fmt(tracking.get('std_cm'))} cm, "
          f"rms {_fmt(tracking.get('rms_cm'))} cm, max {_fmt(tracking.get('max_cm'))} cm, cross-track mean "
          f"{_fmt(tracking.get('cross_track_mean_cm'))} cm, heading rms {_fmt(tracking.get('heading_rms_deg'))} deg "
          f"(after {_fmt(tracking.get('transient_s'))} s)")
    print(f"  vs the controller's own feedback: mean {_fmt(tracking.get('vs_feedback_mean_cm'))} cm")
    print(f"  control: {_fmt(control.get('rate_hz'))} Hz (achieved {_fmt(control.get('achieved_rate_hz'))}), missed periods "
          f"{_fmt(control.get('missed_periods'))}, saturated {_fmt(control.get('saturated_fraction'))}, beta_hat "
          f"{_fmt(control.get('beta_hat_final'))} (true {_fmt(control.get('beta_true'))})")
    if "localization" in metrics:
        loc = metrics["localization"]
        print("  localization: " + ", ".join(f"{k} {_fmt(v)}" for k, v in sorted(loc.items())))
    print(f"  run: {_fmt(run.get('sim_duration_s'))} s simulated in {_fmt(run.get('wall_s'))} s wall (rtf {_fmt(run.get('rtf'))})")
    if "bag" in metrics:
        bag = metrics["bag"]
        lost = bag.get("lost_messages")
        print(f"  bag: {'losses unknown' if lost is None else f'{lost} messages lost'}"
              + (f" ({', '.join(f'{t}: {n}' for t, n in sorted(bag['lost_by_topic'].items()))})" if lost else ""))
    for warning in metrics.get("warnings", []):
        print(f"  WARNING: {warning}")
    print(f"  wrote {len(files)} files to {out}: " + ", ".join(p.name for p in files))

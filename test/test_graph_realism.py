"""Issue 14's realistic floor on the ROS 2 graph: the simulator, bridge and zigbee emulator apply
the scenario's ``plant.profile`` / ``zigbee.profile`` draws (as node parameters) and agree with
the core that applies the same draws (``simulate_on_plant``, ``RssiEmulator`` with its
``RadioEnvironment``).

a. experiment_line, dead-reckoning feedback from the known start (the thesis's setup), lockstep:
   under ``plant.profile=thesis_hall`` the graph agrees with ``simulate_on_plant`` of the same
   scenario (final odometry drift, tracking mean and std), and its drift is far beyond the ideal
   graph run's.
b. the zigbee emulator alone, fed a standing robot's ground truth, under ``zigbee.profile=thesis_hall``:
   reading for reading what the core RssiEmulator gives with the same environment, and the mean of
   its readings stays off the path-loss curve by the field and bias there (a fixed field: averaging
   does not remove it).

Measured numbers are printed (pytest -s) with the prefix "[realism]".
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import graph_helpers as gh  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

LINE = "experiment_line"
ODOM = ("controller.feedback=odom",)
THESIS_HALL = ("plant.profile=thesis_hall",)
RUN_TIMEOUT_S = 1500.0     # a hang detector: 49 s of lockstep ran at 0.15x real time beside other runs
# Graph vs core on thesis_hall, seed 1 (lockstep). Measured 2026-12-20 on the calibrated profile
# (radius_bias -0.007, geometry scale 0.47): drift 8.335 cm graph / 8.405 cm core, tracking mean
# 4.206 / 4.272 cm, std 2.041 / 2.029 cm (gaps 0.84 %, 1.6 %, 0.6 % of the core's); on the
# provisional mid-range profile before it: 18.492 / 18.501, 7.651 / 7.686, 5.022 / 5.001 cm (gaps
# 0.05 %, 0.46 %, 0.42 %). The ideal graph run drifts 0.097 cm. The gaps are relative to the
# figures, so the bounds are too: about 2-4x the largest measured. What differs between the two
# loops (which part of the gap each makes is not measured): the bridge's speed is a 2-period window
# (velocity_window) where the plant loop takes one-period differences, its DAC quantises the
# voltages to 12 bits, and the graph's record ends one period later (the simulator's final state).
DRIFT_GAP_BOUND = 0.025            # of the core's drift; measured 0.0084
TRACKING_MEAN_GAP_BOUND = 0.04     # of the core's tracking mean; measured 0.016
TRACKING_STD_GAP_BOUND = 0.025     # of the core's tracking std; measured 0.006
DRIFT_FACTOR_OVER_IDEAL = 40.0     # measured x86 (8.34 cm against 0.097 cm; x191 on the mid-range profile)


def report(line: str) -> None:
    print(f"[realism] {line}", flush=True)


def final_drift_cm(record) -> float:
    return float(np.hypot(*(record.odom_pose[-1, :2] - record.truth_pose[-1, :2]))) * 100.0


def graph_line(out: Path, overrides: tuple[str, ...]) -> dict:
    from omniguide_cli.report import record_from_bag
    metrics = gh.run_graph(LINE, out, [*ODOM, *overrides], timeout_s=RUN_TIMEOUT_S)
    assert metrics["control"]["missed_periods"] == 0, f"logs in {out / 'logs'}"
    assert gh.bag_diagnostics(out, "omniguide_fpga_bridge")["watchdog_trips"] == "0", out
    tracking = metrics["tracking"]
    return {"drift_cm": final_drift_cm(record_from_bag(out / "bag")), "mean_cm": tracking["mean_cm"],
            "std_cm": tracking["std_cm"], "wall_s": metrics["run"]["wall_s"]}


def core_line(overrides: tuple[str, ...]) -> dict:
    from omniguide_core.evaluation.metrics import tracking_metrics
    from omniguide_core.evaluation.plant_loop import simulate_on_plant
    from omniguide_core.scenario.files import load_scenario
    scenario = load_scenario(LINE, [*ODOM, *overrides])
    began = time.perf_counter()
    record = simulate_on_plant(scenario)
    wall_s = time.perf_counter() - began
    tracking = tracking_metrics(record, scenario.transient_s)
    return {"drift_cm": final_drift_cm(record), "mean_cm": tracking["mean_cm"], "std_cm": tracking["std_cm"],
            "wall_s": wall_s}


# ----------------------------------------------------------------------------------------- a
def test_a_thesis_hall_graph_agrees_with_the_core_plant_loop_and_drifts_far_beyond_ideal(graph_domain,
                                                                                          tmp_path_factory):
    hall = graph_line(tmp_path_factory.mktemp("hall"), THESIS_HALL)
    ideal = graph_line(tmp_path_factory.mktemp("ideal"), ())
    core = core_line(THESIS_HALL)
    for name, run in (("graph thesis_hall", hall), ("core thesis_hall", core), ("graph ideal", ideal)):
        report(f"a {name}: drift {run['drift_cm']:.3f} cm, tracking mean {run['mean_cm']:.3f} cm, "
               f"std {run['std_cm']:.3f} cm, wall {run['wall_s']:.1f} s")
    gaps = {key: abs(hall[key] - core[key]) / core[key] for key in ("drift_cm", "mean_cm", "std_cm")}
    report(f"a graph - core gaps: drift {gaps['drift_cm']:.2%} (bound {DRIFT_GAP_BOUND:.1%}), mean "
           f"{gaps['mean_cm']:.2%} (bound {TRACKING_MEAN_GAP_BOUND:.1%}), std {gaps['std_cm']:.2%} "
           f"(bound {TRACKING_STD_GAP_BOUND:.1%}); drift over ideal x{hall['drift_cm'] / ideal['drift_cm']:.0f}")
    assert gaps["drift_cm"] <= DRIFT_GAP_BOUND
    assert gaps["mean_cm"] <= TRACKING_MEAN_GAP_BOUND
    assert gaps["std_cm"] <= TRACKING_STD_GAP_BOUND
    assert hall["drift_cm"] >= DRIFT_FACTOR_OVER_IDEAL * ideal["drift_cm"]


# ----------------------------------------------------------------------------------------- b
STANDING_POSE = (2.5, 4.0, 0.3)     # inside the thesis's three readers [m, m, rad]
READING_STAMPS = np.round(np.arange(0.0, 40.0 + 1e-9, 0.2), 6)   # one reading per reader each (5 Hz, no stagger)
OUTLIER_CUT_DB = 10.0               # the emulator's +-20 dB multipath excursions, left out of the means
MEAN_TOLERANCE_DB = 0.6             # 4 x the mean's std: sqrt(2^2 + 1/12) dB / sqrt(~190 readings) = 0.15 dB
FIELD_AT_LEAST_DB = 1.5             # some reader sits this far off its curve at the standing pose


def core_readings(params: dict, stamps: np.ndarray) -> list[tuple[float, int, int]]:
    """What the core's RssiEmulator, with the environment the scenario's draws give, reports at
    the standing pose on ``stamps`` through the node's schedule: (stamp, reader, dBm)."""
    from omniguide_core.localization.radio import RssiEmulator
    from omniguide_core.localization.reader_table import SITE_ROW, reader_rows, site_parameters_for
    from omniguide_core.localization.reading_schedule import ReadingSchedule
    readers = reader_rows(params["readers"], 3, "readers")
    A, n = site_parameters_for(readers, reader_rows(params["site_readers"], SITE_ROW, "site_readers"),
                               params["default_true_A"], params["default_true_n"])
    shadowing_db, environment = core_channel()
    emulator = RssiEmulator(readers, A, n, shadowing_db=shadowing_db, sensitivity_dbm=params["sensitivity_dbm"],
                            dropout_prob=params["dropout_prob"], outlier_prob=params["outlier_prob"],
                            outlier_db=params["outlier_db"], rng=np.random.default_rng(params["seed"]),
                            environment=environment)
    schedule = ReadingSchedule([params["rate_hz"]] * len(readers), stagger=False)
    tag = [STANDING_POSE[0], STANDING_POSE[1], params["tag_height"]]
    readings = []
    for stamp in stamps:
        due = schedule.due(float(stamp))
        if due:
            samples = emulator.sample(tag)
            readings += [(float(stamp), i, samples[i][1]) for i in due if samples[i][1] is not None]
    return readings, emulator


EMULATOR_DIAGNOSTICS = "omniguide_localization: zigbee_emulator"
EMULATOR_OVERRIDES = ["controller.feedback=fused", "zigbee.profile=thesis_hall"]


def core_channel():
    from omniguide_core.scenario.files import load_scenario
    from omniguide_core.scenario.realism import radio_channel
    return radio_channel(load_scenario(LINE, EMULATOR_OVERRIDES))


def test_b_the_emulator_node_reads_the_cores_radio_floor(graph_domain, ros_env, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import PointCloud

    from omniguide_ros.convert import make_odometry, sec_to_time
    params_file, params = gh.scenario_params_file(LINE, tmp_path, EMULATOR_OVERRIDES,
                                                  edits={"zigbee_emulator": {"stagger": False}})
    emulator_params = params["zigbee_emulator"]
    assert emulator_params["shadowing_correlation_m"] > 0.0 and len(emulator_params["reader_bias_db"]) == 3
    with gh.Nodes(tmp_path, params_file, ros_env, ["zigbee_emulator"]) as nodes, gh.Probe(graph_domain) as probe:
        probe.record("/zigbee/rssi", PointCloud)
        probe.record("/diagnostics", DiagnosticArray)
        clock = probe.publisher("/clock", Clock)
        truth = probe.publisher("/sim/ground_truth", Odometry)

        def emulator_says() -> dict[str, str]:
            return gh.diagnostic_values(probe.received("/diagnostics"), EMULATOR_DIAGNOSTICS)
        probe.wait_for_subscribers("/sim/ground_truth", 1, timeout_s=90.0)
        # The emulator's /zigbee/rssi writer has matched the probe's reader: nothing it sends is lost.
        gh.wait_for(lambda: int(emulator_says().get("rssi_subscribers", 0)) >= 1, 30.0,
                    "the emulator's /zigbee/rssi writer to match the probe")
        for stamp in READING_STAMPS:
            clock.publish(Clock(clock=sec_to_time(float(stamp))))
            truth.publish(make_odometry(sec_to_time(float(stamp)), "map", "base_link", np.array(STANDING_POSE),
                                        np.zeros(3)))
            time.sleep(0.01)
        expected, emulator = core_readings(emulator_params, READING_STAMPS)
        # Every stamp taken, then every reading the emulator counted: none in flight is missed.
        gh.wait_for(lambda: int(emulator_says().get("stamps", 0)) == len(READING_STAMPS), 30.0,
                    f"the emulator to count {len(READING_STAMPS)} ground-truth stamps")
        sent = int(emulator_says()["readings"])
        gh.wait_for(lambda: sum(len(m.points) for _, m in probe.received("/zigbee/rssi")) >= sent, 30.0,
                    f"the {sent} readings the emulator sent on /zigbee/rssi")
        nodes.assert_alive()
    published = []
    for _, msg in probe.received("/zigbee/rssi"):
        channels = {c.name: list(c.values) for c in msg.channels}
        published += [(round(gh.stamp_s(msg), 6), int(i), int(r))
                      for i, r in zip(channels["reader_id"], channels["rssi_dbm"])]
    assert published == expected
    # The mean at a standing robot stays off the path-loss curve by the field and the bias there.
    tag = [STANDING_POSE[0], STANDING_POSE[1], emulator_params["tag_height"]]
    curve = emulator.mean_rssi(tag)
    static = emulator.environment.static_offsets_db(tag)
    rows = []
    for reader in range(3):
        values = np.array([r for _, i, r in published if i == reader], dtype=float)
        values = values[np.abs(values - np.median(values)) < OUTLIER_CUT_DB]
        rows.append((reader, values.size, values.mean() - curve[reader], static[reader]))
    report("b standing robot, mean reading - path-loss curve vs field + bias: " + ", ".join(
        f"reader {i} ({n} readings) {off:+.2f} dB vs {s:+.2f} dB" for i, n, off, s in rows))
    assert all(abs(off - s) <= MEAN_TOLERANCE_DB for _, _, off, s in rows)
    assert max(abs(s) for *_, s in rows) >= FIELD_AT_LEAST_DB

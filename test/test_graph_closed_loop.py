"""The closed loop on the ROS 2 graph: simulator, FPGA bridge and controller as separate processes.

Every run goes through the orchestrator (omniguide_cli.orchestrate.run_graph_scenario) on this
module's DDS domain, in lockstep. Runs are cached per module, so one run serves every claim it
can: the 60 s via-points run with dead-reckoning feedback is the tracking run (a) and the model
comparison (c). How fast lockstep runs against real time is a benchmark (benchmarks/loop.py,
docs/RESULTS.md), not a test: a wall-time assertion fails whenever the machine is busy.

Measured numbers are printed (pytest -s) with the prefix "[graph]".
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import graph_helpers as gh  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

EXPERIMENTS = ["experiment_line", "experiment_via_points"]
THESIS_MEAN_CM = {"experiment_line": 8.874, "experiment_via_points": 9.248}   # Tables 3.2 and 3.3
NODES = ("simulator", "bridge", "controller")   # the loop; the graph may hold more (localization)
# The loop's own tests run on dead reckoning from the known start, as the thesis's experiments did
# (the scenarios' fused default would add the 48 s pose initialization and test localization).
ODOM = ("controller.feedback=odom",)
TRUTH = ("controller.feedback=truth",)
SHORT_RUN = ("duration_s=8", "transient_s=2")   # the determinism runs: catch-up at 24 V included
WEAK_MOTORS = ("plant.k=0.009",)                  # 40 % below the nominal 0.015 Nm/V
WEAK_MOTOR_RUN = ("duration_s=30",)               # e: the first half of the via-points route
# Lockstep runs with one seed are deterministic (test d) but for a bridge watchdog trip on a loaded
# machine (one in a rerun at load 11 moved the line's figures in the 4th digit), so the bounds sit
# 2-3x from what they gave, measured on bdd678d/2026-12-20 (line / via points):
# a: dead reckoning (odom feedback): ground-truth mean 0.1024 / 0.1067 cm (the bound was the
#    thesis's 8.874 / 9.248 cm), the controller's own error 0.0013 / 0.0005 cm (the bound was 1 cm).
ODOM_MEAN_CM_MAX = 0.3
ODOM_VS_FEEDBACK_CM_MAX = 0.005
# b: ground-truth feedback: mean 0.00159 / 0.00121 cm (the bound was 1 cm).
TRUTH_MEAN_CM_MAX = 0.004
# c: graph against the core model: within RELATIVE_TOLERANCE of each other, or both below a floor
# about 2-3x the graph's own figure where they differ by a ratio that means nothing (was: within
# 20 % or 0.5 cm). On truth feedback the line agrees within 2 % (rms 0.002198 / 0.002175, max
# 0.01844 / 0.01813 cm); the via points, with no saturation, differ 8x at 1e-3 cm (mean 0.001207 /
# 0.000144 cm, max 0.002489 / 0.000301 cm). On odometry the graph's encoder quantisation and PyBullet
# contact make its ground-truth error 40-600x the model's (line mean 0.1024 / 0.0024, via points
# 0.1067 / 0.00016 cm); its own feedback error 0.0013 / 0.0016 (line), 0.00051 / 0.00015 (via points).
RELATIVE_TOLERANCE = 0.05      # was 0.2
FLOOR_CM = {
    # graph up to: 0.1067, 0.1136, 0.1649, 0.0433 cm; vs feedback 0.0016 cm (the model's, line)
    "odom": {"mean_cm": 0.3, "rms_cm": 0.3, "max_cm": 0.4, "cross_track_mean_cm": 0.12, "vs_feedback_mean_cm": 0.005},
    # graph (via points): 0.001207, 0.001355, 0.002489, 0.000878 cm; vs feedback = mean
    "truth": {"mean_cm": 0.004, "rms_cm": 0.004, "max_cm": 0.008, "cross_track_mean_cm": 0.003,
              "vs_feedback_mean_cm": 0.004},
}
BETA_RELATIVE_TOLERANCE = 0.02     # beta_hat_final: 3.442 / 3.459 (0.5 %) on the line's odometry; was 0.2
SATURATED_TOLERANCE = 0.005        # saturated_fraction: 0.2230 / 0.2216 on the line; was 0.02
ADAPTIVE_TOLERANCE = 0.05                         # e: adaptive may be up to 5 % worse than (3.38)
RUN_TIMEOUT_S = 900.0          # a hang detector, not a speed test: a busy 2-core machine runs at a fraction of real time


def report(line: str) -> None:
    print(f"[graph] {line}", flush=True)


@pytest.fixture(scope="module")
def graph_run(graph_domain, tmp_path_factory):
    """run(scenario, *overrides, repeat=0) -> (metrics, out dir); each distinct run happens once per
    module (``repeat`` > 0 asks for another run of the same scenario)."""
    cache: dict[tuple, tuple[dict, Path]] = {}

    def run(scenario: str, *overrides: str, repeat: int = 0) -> tuple[dict, Path]:
        key = (scenario, overrides, repeat)
        if key not in cache:
            out = tmp_path_factory.mktemp(scenario)
            cache[key] = None, out     # a failed run is not repeated by the next test that needs it
            metrics = gh.run_graph(scenario, out, list(overrides), timeout_s=RUN_TIMEOUT_S)
            trips = gh.bag_diagnostics(out, "omniguide_fpga_bridge").get("watchdog_trips")
            report(f"{scenario} {list(overrides)}: sim {metrics['run']['sim_duration_s']} s in "
                   f"{metrics['run']['wall_s']:.1f} s wall, bridge watchdog trips {trips}")
            cache[key] = metrics, out
        metrics, out = cache[key]
        assert metrics is not None, f"the run {scenario} {list(overrides)} failed earlier; logs in {out / 'logs'}"
        codes = json.loads((out / "exit_codes.json").read_text())["exit_codes"]
        assert set(NODES) <= set(codes) and all(code == 0 for code in codes.values()), \
            f"exit codes {codes}; logs in {out / 'logs'}"
        return metrics, out

    return run


@pytest.fixture(scope="module")
def model_run():
    cache: dict[tuple, dict] = {}

    def run(scenario: str, *overrides: str) -> dict:
        key = (scenario, overrides)
        if key not in cache:
            cache[key] = gh.run_model(scenario, list(overrides))
        return cache[key]

    return run


def expected_samples(metrics: dict, period_s: float = 0.01) -> int:
    """Controller periods from transient_s to the end of the run, both ends included."""
    tracking = metrics["tracking"]
    return int(round((metrics["run"]["sim_duration_s"] - tracking["transient_s"]) / period_s)) + 1


def close(a: float, b: float, absolute: float, relative: float = RELATIVE_TOLERANCE) -> bool:
    """a and b within ``relative`` of the larger or within ``absolute`` of each other."""
    return abs(a - b) <= max(absolute, relative * max(abs(a), abs(b)))


# ----------------------------------------------------------------------------------------- a
@pytest.mark.parametrize("scenario", EXPERIMENTS)
def test_a_dead_reckoning_feedback_tracks_within_1cm(graph_run, scenario):
    metrics, _ = graph_run(scenario, *ODOM)
    tracking, control = metrics["tracking"], metrics["control"]
    report(f"a {scenario}: vs_feedback_mean_cm {tracking['vs_feedback_mean_cm']:.4f}, mean_cm (ground truth) "
           f"{tracking['mean_cm']:.4f} (thesis {THESIS_MEAN_CM[scenario]}), std_cm {tracking['std_cm']:.4f}, "
           f"max_cm {tracking['max_cm']:.4f}, saturated {control['saturated_fraction']:.3f}, "
           f"beta_hat {control['beta_hat_final']:.4f}, missed {control['missed_periods']}")
    assert metrics["scenario"]["feedback"] == "odom" and metrics["run"]["mode"] == "lockstep"
    assert tracking["n_samples"] == expected_samples(metrics), "the run lost controller periods"
    assert control["missed_periods"] == 0
    assert tracking["vs_feedback_mean_cm"] < ODOM_VS_FEEDBACK_CM_MAX
    # On a simulated floor dead reckoning drifts far less than on the thesis's real one: encoder
    # quantisation only, a millimetre.
    assert tracking["mean_cm"] < ODOM_MEAN_CM_MAX < THESIS_MEAN_CM[scenario]


# ----------------------------------------------------------------------------------------- b
@pytest.mark.parametrize("scenario", EXPERIMENTS)
def test_b_ground_truth_feedback_tracks_within_1cm(graph_run, scenario):
    metrics, _ = graph_run(scenario, *TRUTH)
    tracking = metrics["tracking"]
    report(f"b {scenario} truth feedback: mean_cm {tracking['mean_cm']:.4f}, max_cm {tracking['max_cm']:.4f}, "
           f"vs_feedback_mean_cm {tracking['vs_feedback_mean_cm']:.4f}")
    assert metrics["scenario"]["feedback"] == "truth"
    assert tracking["n_samples"] == expected_samples(metrics)
    assert metrics["control"]["missed_periods"] == 0
    assert tracking["mean_cm"] < TRUTH_MEAN_CM_MAX
    # With truth feedback the controller's own error is the ground-truth error.
    assert tracking["vs_feedback_mean_cm"] == pytest.approx(tracking["mean_cm"], rel=1e-6, abs=1e-9)


# ----------------------------------------------------------------------------------------- c
@pytest.mark.parametrize("feedback", [ODOM, TRUTH], ids=["odom", "truth"])
@pytest.mark.parametrize("scenario", EXPERIMENTS)
def test_c_graph_agrees_with_the_core_model_runner(graph_run, model_run, scenario, feedback):
    graph, _ = graph_run(scenario, *feedback)
    model = model_run(scenario, *feedback)
    rows = []
    for key in ("mean_cm", "rms_cm", "max_cm", "cross_track_mean_cm", "vs_feedback_mean_cm"):
        g, m = graph["tracking"][key], model["tracking"][key]
        floor = FLOOR_CM[graph["scenario"]["feedback"]][key]
        rows.append((key, g, m, close(g, m, 0.0) or max(g, m) <= floor))
    g_beta, m_beta = graph["control"]["beta_hat_final"], model["control"]["beta_hat_final"]
    rows.append(("beta_hat_final", g_beta, m_beta, close(g_beta, m_beta, 0.0, BETA_RELATIVE_TOLERANCE)))
    g_sat, m_sat = graph["control"]["saturated_fraction"], model["control"]["saturated_fraction"]
    rows.append(("saturated_fraction", g_sat, m_sat, close(g_sat, m_sat, SATURATED_TOLERANCE, 0.0)))
    report(f"c {scenario} {list(feedback)}: " +
           ", ".join(f"{key} graph {g:.4g} model {m:.4g}" for key, g, m, _ in rows))
    assert graph["tracking"]["n_samples"] == model["tracking"]["n_samples"] + 1   # + the final state
    assert [key for key, *_, ok in rows if not ok] == []


# ----------------------------------------------------------------------------------------- d
def test_d_lockstep_runs_with_one_seed_are_identical(graph_run):
    first, first_out = graph_run("experiment_line", *ODOM, *SHORT_RUN)
    second, second_out = graph_run("experiment_line", *ODOM, *SHORT_RUN, repeat=1)
    # Lockstep is deterministic as long as the controller answers every period before the
    # bridge's 100 ms wall-clock watchdog gives it 0 V: say so if the machine was too loaded.
    for out in (first_out, second_out):
        assert gh.bag_diagnostics(out, "omniguide_fpga_bridge")["watchdog_trips"] == "0", out
    report(f"d twice experiment_line 8 s: mean_cm {first['tracking']['mean_cm']!r} / "
           f"{second['tracking']['mean_cm']!r}, beta_hat {first['control']['beta_hat_final']!r} / "
           f"{second['control']['beta_hat_final']!r}")
    assert first["scenario"]["seed"] == second["scenario"]["seed"] == 1
    assert first["tracking"]["n_samples"] == expected_samples(first)
    assert first["tracking"] == second["tracking"]
    assert first["control"] == second["control"]
    assert first["run"]["sim_duration_s"] == second["run"]["sim_duration_s"] == 8.0


# ----------------------------------------------------------------------------------------- e
def controller_state_series(out: Path, name: str) -> np.ndarray:
    from omniguide_cli.bag import read_messages
    messages = read_messages(out / "bag", ["/controller/state"])["/controller/state"]
    index = list(messages[0][1].name).index(name)
    return np.array([m.position[index] for _, m in messages])


def test_e_weak_motors_adaptive_keeps_beta_hat_in_band_and_tracks_as_well(graph_run):
    from omniguide_core.platform.params import ControllerGains, RobotParams
    adaptive, adaptive_out = graph_run("experiment_via_points", *ODOM, *WEAK_MOTORS, *WEAK_MOTOR_RUN)
    fixed, _ = graph_run("experiment_via_points", *ODOM, *WEAK_MOTORS, *WEAK_MOTOR_RUN, "controller.type=backstepping")
    beta_nominal = RobotParams().beta
    low, high = (f * beta_nominal for f in ControllerGains().beta_band)
    beta_hat = controller_state_series(adaptive_out, "beta_hat")
    report(f"e plant.k=0.009 via points 30 s: adaptive mean_cm {adaptive['tracking']['mean_cm']:.5f}, "
           f"backstepping {fixed['tracking']['mean_cm']:.5f}; beta_hat in [{beta_hat.min():.4f}, "
           f"{beta_hat.max():.4f}], final {adaptive['control']['beta_hat_final']:.4f}, band [{low:.3f}, {high:.3f}], "
           f"true {adaptive['control']['beta_true']:.4f}")
    assert adaptive["scenario"]["controller"] == "adaptive" and fixed["scenario"]["controller"] == "backstepping"
    assert adaptive["control"]["beta_true"] == pytest.approx(RobotParams().wheel_radius / 0.009)
    assert beta_hat.size == adaptive["tracking"]["n_samples"] + int(round(5.0 / 0.01))   # the whole run
    assert np.all(np.isfinite(beta_hat))
    assert low - 1e-9 <= beta_hat.min() and beta_hat.max() <= high + 1e-9
    assert adaptive["tracking"]["mean_cm"] <= fixed["tracking"]["mean_cm"] * (1.0 + ADAPTIVE_TOLERANCE)

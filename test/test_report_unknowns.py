"""report (``./omniguide report``, the orchestrator's metrics of a recorded run), no ROS: a wall time
or a mode the bag does not hold is reported as unknown, never made up (issue 19: a missing wall_s
used to become 1e-9 s, a real-time factor of ~1e10, and a missing mode "lockstep")."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omniguide_cli import report
from omniguide_core.evaluation.run_record import RunRecord

SCENARIO_INFO = {"name": "line", "seed": 1, "controller": "adaptive", "feedback": "odom", "rate_hz": 100.0,
                 "transient_s": 0.0}


def _record(n: int = 201) -> RunRecord:
    t = np.arange(n) / 100.0
    reference = np.column_stack((0.2 * t, np.zeros(n), np.zeros(n)))
    return RunRecord(t=t, truth_pose=reference + [0.01, 0.0, 0.0], reference_pose=reference, feedback_pose=reference,
                     voltage=np.zeros((n, 4)), saturated=np.zeros(n, dtype=bool), beta_hat=np.full(n, 3.0))


def test_known_wall_time_and_mode_are_reported_as_recorded():
    metrics, warnings = report.run_metrics(_record(), SCENARIO_INFO, {"wall_s": 4.0, "mode": "realtime"})
    assert warnings == []
    assert metrics["run"] == {"sim_duration_s": 2.0, "wall_s": 4.0, "rtf": 0.5, "mode": "realtime"}


@pytest.mark.parametrize("run", [{}, {"wall_s": None, "mode": ""}, {"wall_s": 0.0}, {"wall_s": math.nan},
                                 {"wall_s": -1.0}, {"wall_s": "3"}], ids=["absent", "empty", "zero", "nan",
                                                                         "negative", "text"])
def test_missing_wall_time_and_mode_are_unknown_with_a_warning(run, capsys, tmp_path):
    metrics, warnings = report.run_metrics(_record(), SCENARIO_INFO, run)
    assert metrics["run"]["wall_s"] is None and metrics["run"]["rtf"] is None
    assert metrics["run"]["mode"] == "unknown"
    assert metrics["run"]["sim_duration_s"] == 2.0       # what the bag does hold is still there
    assert any("wall time is not in the bag" in w for w in warnings)
    assert any("mode is not in the bag" in w for w in warnings)
    metrics["warnings"] = warnings
    report.print_summary(metrics, [], tmp_path)
    printed = capsys.readouterr().out
    assert "mode unknown" in printed and "in unknown s wall (rtf unknown)" in printed
    assert "lockstep" not in printed and "e+" not in printed      # no invented mode, no 1e10 rtf
    assert printed.count("WARNING") == 2


def test_a_known_mode_with_a_missing_wall_time_keeps_the_mode():
    metrics, warnings = report.run_metrics(_record(), SCENARIO_INFO, {"mode": "lockstep"})
    assert metrics["run"]["mode"] == "lockstep" and metrics["run"]["rtf"] is None
    assert len(warnings) == 1


def test_a_run_that_ends_within_its_transient_reports_its_tracking_unknown_and_why(capsys, tmp_path):
    """A fused run whose pose initialization was retried: 2 s of record after it, a 15 s transient."""
    info = {**SCENARIO_INFO, "transient_s": 15.0}
    metrics, warnings = report.run_metrics(_record(), info, {"wall_s": 4.0, "mode": "lockstep"},
                                           initialization={"init_time_s": 94.07})
    assert warnings == ["tracking unknown: no samples after a transient of 15.0 s (record lasts 2.000 s); "
                        "the pose initialization ended at 94.07 s of sim time"]
    assert metrics["run"]["sim_duration_s"] == 2.0 and metrics["control"]["rate_hz"] == 100.0
    metrics["warnings"] = warnings
    report.print_summary(metrics, [], tmp_path)
    printed = capsys.readouterr().out
    assert "tracking vs ground truth: mean unknown cm" in printed and printed.count("WARNING") == 1

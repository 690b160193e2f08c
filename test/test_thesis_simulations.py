"""The Chapter 3 simulation table (./omniguide model figures, the accuracy benchmark, README): one
list of cases, one row function, one table, whoever asks."""
from __future__ import annotations

from omniguide_cli import figures


def test_the_cases_are_figure_3_5s_eight_goals_then_figures_3_6_to_3_9():
    cases = figures.thesis_simulation_cases()
    assert [case for case, _, _ in cases] == [f"regulation n={n}" for n in range(8)] + [
        "thesis_line", "thesis_circle", "thesis_ellipse", "thesis_cardioid"]
    goals = {overrides[0] for _, scenario, overrides in cases if scenario == "thesis_regulation"}
    assert len(goals) == 8


def test_a_regulation_row_reports_the_final_distance_to_its_goal_and_a_table_line():
    case, scenario, overrides = figures.thesis_simulation_cases()[4]        # goal (-1, 0, pi)
    row, record = figures.thesis_simulation(case, scenario, overrides)
    assert row["case"] == "regulation n=4"
    assert row["final_cm"] < 1e-3 and row["max_cm"] > row["mean_cm"] > 0.0
    assert abs(record.truth_pose[-1, 0] + 1.0) < 1e-5
    header, rule, line = figures.table_lines([row])
    assert header.startswith("| case |") and rule.startswith("|---")
    assert line.startswith("| regulation n=4 | ") and f"final {row['final_cm']:.2e}" in line

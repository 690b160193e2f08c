"""test/fixtures/regenerate.py's metric_diff, no ROS: what a fixture regeneration prints for review."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

FIXTURES = Path(__file__).resolve().parent / "fixtures"
_spec = importlib.util.spec_from_file_location("fixtures_regenerate", FIXTURES / "regenerate.py")
regenerate = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = regenerate      # its dataclasses look their module up
_spec.loader.exec_module(regenerate)


def test_every_changed_figure_is_listed_and_wall_clock_ones_are_marked():
    old = {"metrics": {"tracking": {"mean_cm": 0.1, "n_samples": 701}, "run": {"wall_s": 12.0, "mode": "lockstep"}},
           "counts": {"/odom": 1201}}
    new = {"metrics": {"tracking": {"mean_cm": 0.15, "n_samples": 701}, "run": {"wall_s": 9.0, "mode": "lockstep"},
                       "bag": {"lost_messages": 0}},
           "counts": {"/odom": 1200}}
    lines = regenerate.metric_diff(old, new)
    assert lines == ["counts./odom: 1201 -> 1200 (-0.0833 %)",
                     "metrics.bag.lost_messages: '(absent)' -> 0",
                     "metrics.run.wall_s: 12.0 -> 9.0 (-25 %)  [wall clock]",
                     "metrics.tracking.mean_cm: 0.1 -> 0.15 (+50 %)"]


def test_an_unchanged_fixture_has_no_diff_and_a_new_one_says_so():
    figures = {"metrics": {"tracking": {"mean_cm": 0.1}}, "counts": {"/odom": 1201}}
    assert regenerate.metric_diff(figures, figures) == []
    assert regenerate.metric_diff(None, figures) == ["(no old fixture: nothing to compare)"]


def test_the_shipped_fixtures_have_the_figures_the_diff_reads():
    for name in regenerate.FIXTURES:
        figures = regenerate._old_figures(FIXTURES / name)
        assert figures is not None and figures["metrics"]["tracking"] and figures["counts"], name

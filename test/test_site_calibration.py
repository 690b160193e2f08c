"""Per-site ZigBee calibration: a scenario names its own calibration file (zigbee.calibration), and
``./omniguide calibrate --out FILE`` merges a survey into an existing file instead of replacing it.

A new floor here: three readers nowhere near the shipped seven, calibrated into a file beside its
scenario. Its run parameters and a short fused run on the core model use that file; the shipped
config/zigbee_calibration.yaml is never written (its bytes are compared before and after).
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from omniguide_cli import calibrate
from omniguide_core.localization.reader_table import calibrations_for, merge_calibration_rows
from omniguide_core.localization.run_params import calibration_file, localization_run_params
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.platform.params import load_ros_params
from omniguide_core.scenario.files import load_scenario
from omniguide_core.scenario.schema import ScenarioError, scenario_to_dict

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "config" / "zigbee_calibration.yaml"
NEW_FLOOR = [[10.0, 10.0, 0.8], [16.0, 10.0, 0.8], [13.0, 15.0, 0.8]]


def shipped_digest() -> str:
    return hashlib.sha256(SHIPPED.read_bytes()).hexdigest()


def run_calibrate(*args: str) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert calibrate.main(list(args)) == 0
    return out.getvalue()


def rows_of(path: Path) -> np.ndarray:
    localizer = load_ros_params(path, "localizer")["calibrated_readers"]
    assert load_ros_params(path, "ekf")["calibrated_readers"] == localizer
    return np.asarray(localizer, dtype=float).reshape(-1, 6)


@pytest.fixture(scope="module")
def new_floor(tmp_path_factory) -> Path:
    """site/new_floor.yaml (its own readers, zigbee.calibration: new_floor_calibration.yaml beside
    it) and that calibration, made by ./omniguide calibrate --readers ... --out."""
    before = shipped_digest()
    site = tmp_path_factory.mktemp("site")
    printed = run_calibrate("--readers", json.dumps(NEW_FLOOR), "--out", str(site / "new_floor_calibration.yaml"))
    assert "merged" not in printed                       # a new file: nothing to merge into
    assert (site / "new_floor_calibration_curves.png").is_file()   # the curves beside it, not docs/figures
    document = yaml.safe_load((REPO / "config" / "scenarios" / "via_points_example.yaml").read_text())
    document.update(name="new_floor", initial_pose=[12.0, 11.0, 1.5708],
                    trajectory={"type": "waypoints", "waypoints": [[12.5, 12.0], [13.5, 12.5]],
                                "speed_limit_mps": 0.2, "accel_limit_mps2": 0.1})
    document["zigbee"] = {"readers": NEW_FLOOR, "shadowing_db": 4.0, "rate_hz": 5,
                          "calibration": "new_floor_calibration.yaml"}
    (site / "new_floor.yaml").write_text(yaml.safe_dump(document, sort_keys=False))
    assert shipped_digest() == before
    return site


def test_a_new_floor_names_its_calibration_and_its_run_parameters_use_it(new_floor):
    before = shipped_digest()
    scenario = load_scenario(new_floor / "new_floor.yaml")
    assert scenario.zigbee.calibration == str(new_floor / "new_floor_calibration.yaml")
    assert calibration_file(REPO / "config", scenario) == new_floor / "new_floor_calibration.yaml"
    params, extra = localization_run_params(REPO / "config", scenario, {"wheel_radius": 0.0508}, 0.2, 0.1)
    rows = rows_of(new_floor / "new_floor_calibration.yaml")
    for node in ("localizer", "ekf"):
        assert params[node]["calibrated_readers"] == rows.ravel().tolist()
        assert params[node]["readers"] == [v for r in NEW_FLOOR for v in r]
    assert extra > 0.0
    # the shipped calibration does not cover this floor: without its own file the run is refused
    default = load_scenario(new_floor / "new_floor.yaml", ["zigbee.calibration=null"])
    assert default.zigbee.calibration is None
    with pytest.raises(LocalizationError, match="no calibration.*--out .*zigbee_calibration.yaml"):
        localization_run_params(REPO / "config", default, {}, 0.2, 0.1)
    # the resolved scenario (what a run writes to DIR/scenario.yaml) still names the same file
    copy = new_floor / "elsewhere"
    copy.mkdir(exist_ok=True)
    (copy / "scenario.yaml").write_text(yaml.safe_dump(scenario_to_dict(scenario), sort_keys=False))
    assert load_scenario(copy / "scenario.yaml") == scenario
    assert shipped_digest() == before


def test_a_new_floor_runs_fused_on_the_core_model_with_its_calibration(new_floor):
    from omniguide_core.evaluation.runner import simulate
    from omniguide_core.localization.fused_estimator import radio_site_from_config
    before = shipped_digest()
    scenario = load_scenario(new_floor / "new_floor.yaml", ["duration_s=12"])
    z = scenario.zigbee
    with pytest.raises(LocalizationError, match="no calibration"):       # the shipped file has no such readers
        radio_site_from_config(REPO / "config", z.readers, z.shadowing_db, z.rate_hz)
    site = radio_site_from_config(REPO / "config", z.readers, z.shadowing_db, z.rate_hz,
                                  calibration=calibration_file(REPO / "config", scenario))
    rows = rows_of(new_floor / "new_floor_calibration.yaml")
    assert [c.A for c in site.calibrations] == rows[:, 3].tolist()
    record = simulate(scenario, physics_hz=100.0, radio_site=site)
    after = record.t >= scenario.transient_s
    fused_cm = 100.0 * np.hypot(*(record.feedback_pose[after, :2] - record.truth_pose[after, :2]).T)
    rms = float(np.sqrt(np.mean(fused_cm ** 2)))
    print(f"[site calibration] new floor, fused on the core model: EKF error rms {rms:.2f} cm over "
          f"{after.sum()} periods; fitted A {np.round(rows[:, 3], 2).tolist()}, n {np.round(rows[:, 4], 3).tolist()}")
    assert np.all(np.isfinite(record.feedback_pose)) and 0.0 < rms < 30.0
    assert shipped_digest() == before


def test_a_relative_calibration_is_found_beside_the_scenario_then_in_config_and_a_missing_one_is_refused(new_floor):
    scenario = load_scenario(new_floor / "new_floor.yaml", ["zigbee.calibration=zigbee_calibration.yaml"])
    assert scenario.zigbee.calibration == str(SHIPPED)          # not beside the scenario: config/'s
    with pytest.raises(ScenarioError, match="zigbee.calibration.*no such calibration file"):
        load_scenario(new_floor / "new_floor.yaml", ["zigbee.calibration=nowhere.yaml"])
    with pytest.raises(ScenarioError, match="zigbee.calibration"):
        load_scenario(new_floor / "new_floor.yaml", ["zigbee.calibration=3"])
    with pytest.raises(ScenarioError, match="zigbee.calibrations.*unknown key"):
        load_scenario(new_floor / "new_floor.yaml", ["zigbee.calibrations=x.yaml"])


def test_merge_calibration_rows_keeps_replaces_and_adds():
    existing = np.array([[0.0, 0.0, 1.0, -50.0, 2.5, 4.0],
                         [5.0, 0.0, 1.0, -51.0, 2.6, 4.1],
                         [0.0, 5.0, 1.0, -52.0, 2.7, 4.2]])
    surveyed = np.array([[5.004, 0.0, 1.0, -49.0, 2.4, 3.9],     # the same reader (within 1 cm): replaced
                         [9.0, 9.0, 1.0, -48.0, 2.3, 3.8]])       # a new one: added
    rows, status = merge_calibration_rows(existing, surveyed)
    assert status == ["kept", "replaced", "kept", "added"]
    np.testing.assert_array_equal(rows[[0, 2]], existing[[0, 2]])
    np.testing.assert_array_equal(rows[[1, 3]], surveyed)
    with pytest.raises(LocalizationError, match="same reader"):
        merge_calibration_rows(existing, np.vstack([surveyed[0], surveyed[0] + [0.001, 0, 0, 0, 0, 0]]))


def test_calibrate_merges_into_an_existing_file_and_replace_overwrites_it(tmp_path):
    before = shipped_digest()
    target = tmp_path / "zigbee_calibration.yaml"
    shutil.copy(SHIPPED, target)
    # re-running the shipped survey over a copy of its file gives the same file, byte for byte
    printed = run_calibrate("--out", str(target), "--figure", "")
    assert "7 readers re-surveyed, 0 added, 0 kept" in printed
    assert target.read_bytes() == SHIPPED.read_bytes()
    shipped_rows = rows_of(SHIPPED)
    # one shipped reader re-surveyed (another seed) and one new: the other six rows are kept as they were
    again = [list(shipped_rows[1, :3]), [8.0, 8.0, 0.75]]
    printed = run_calibrate("--readers", json.dumps(again), "--seed", "5", "--out", str(target), "--figure", "")
    assert "1 readers re-surveyed, 1 added, 6 kept" in printed
    merged = rows_of(target)
    assert len(merged) == 8
    np.testing.assert_array_equal(np.delete(merged[:7], 1, axis=0), np.delete(shipped_rows, 1, axis=0))
    np.testing.assert_array_equal(merged[1, :3], shipped_rows[1, :3])
    assert merged[1, 3] != shipped_rows[1, 3]                     # its new fit
    np.testing.assert_array_equal(merged[7, :3], [8.0, 8.0, 0.75])
    header = target.read_text()
    assert "--seed 5" in header and "earlier: `./omniguide calibrate --shadowing-db 4 --seed 0" in header
    assert "6 rows kept from the file as it was" in header
    # every reader of a shipped scenario still has its calibration
    scenario = load_scenario("experiment_via_points")
    calibrations_for(np.array(scenario.zigbee.readers), merged)
    # --replace: this survey only
    run_calibrate("--readers", json.dumps(again), "--seed", "5", "--out", str(target), "--figure", "", "--replace")
    np.testing.assert_array_equal(rows_of(target), merged[[1, 7]])
    # a file that is not a calibration is not merged into
    (tmp_path / "other.yaml").write_text("controller:\n  ros__parameters:\n    rate_hz: 100.0\n")
    with pytest.raises(ValueError, match="not a calibration file"):
        run_calibrate("--readers", json.dumps(again), "--out", str(tmp_path / "other.yaml"), "--figure", "")
    assert shipped_digest() == before


# ------------------------------------------------------------------------------------------
# A radio floor that is not ideal: each run surveys its own site (calibration.site_survey_rows)
# ------------------------------------------------------------------------------------------

def fused_line(*overrides: str):
    return load_scenario("experiment_line", ["controller.feedback=fused", *overrides])


def run_rows(scenario) -> tuple[dict, np.ndarray]:
    from omniguide_cli.run_params import build_run_params
    params = build_run_params(scenario, Path("/dev/null"), "lockstep")
    rows = np.asarray(params["localizer"]["calibrated_readers"], dtype=float).reshape(-1, 6)
    assert params["ekf"]["calibrated_readers"] == params["localizer"]["calibrated_readers"]
    return params, rows


def test_an_ideal_radio_runs_on_the_shipped_calibration_as_before():
    from omniguide_core.scenario.realism import surveys_its_site
    scenario = fused_line()
    assert not surveys_its_site(scenario)
    _, rows = run_rows(scenario)
    np.testing.assert_array_equal(rows, rows_of(SHIPPED))          # its rows as they are, bit for bit


def test_the_survey_of_a_biased_site_absorbs_each_readers_bias_into_its_A():
    """Reader biases b_i only (fields off: shadowing independent per reading, 4 dB, plus 2 dB of
    fast fading): RSSI = (A_i + b_i) - 10 n_i log10 d + noise, so the least-squares intercept is
    A_i + b_i, within its standard error sigma sqrt(sum x^2 / (N sum (x - xbar)^2)), x = -10 log10 d,
    and n_i within sigma / sqrt(sum (x - xbar)^2)."""
    from omniguide_core.localization.calibration import (
        SURVEY_MARGIN_M,
        SURVEY_READINGS,
        SURVEY_SPACING_M,
        calibration_grid,
    )
    from omniguide_core.scenario.realism import surveys_its_site, zigbee_emulator_parameters
    scenario = fused_line("zigbee.profile=thesis_hall", "zigbee.shadowing_correlation_m=0", "seed=3")
    assert surveys_its_site(scenario)
    params, rows = run_rows(scenario)
    emulator = params["zigbee_emulator"]
    bias = np.array(zigbee_emulator_parameters(scenario)["reader_bias_db"])
    readers = np.array(emulator["readers"]).reshape(-1, 3)
    site = np.array(emulator["site_readers"]).reshape(-1, 5)
    true = np.array([site[np.argmin(np.linalg.norm(site[:, :3] - r, axis=1)), 3:5] for r in readers])
    grid = calibration_grid(readers, SURVEY_SPACING_M, SURVEY_MARGIN_M)
    sigma = math.hypot(4.0, 2.0)
    checked = 0
    for i, reader in enumerate(readers):
        d = np.linalg.norm(np.column_stack([grid, np.full(len(grid), emulator["tag_height"])]) - reader, axis=1)
        x = np.repeat(-10.0 * np.log10(d), SURVEY_READINGS)
        sxx = float(np.sum((x - x.mean()) ** 2))
        se_A, se_n = sigma * math.sqrt(float(np.sum(x ** 2)) / (x.size * sxx)), sigma / math.sqrt(sxx)
        assert abs(rows[i, 3] - (true[i, 0] + bias[i])) < 3.0 * se_A, (i, rows[i, 3], true[i, 0], bias[i], se_A)
        assert abs(rows[i, 4] - true[i, 1]) < 3.0 * se_n, (i, rows[i, 4], true[i, 1], se_n)
        assert abs(rows[i, 5] - sigma) < 0.15 * sigma          # the residual: the per-reading std
        checked += abs(bias[i]) > 3.0 * se_A                   # a bias the survey must have found
    assert checked >= 1, f"no bias beyond the fit's error at this seed: {bias}, se {se_A:.2f} dB"


def test_a_site_with_a_calibration_of_its_own_keeps_it(new_floor):
    from omniguide_core.scenario.realism import surveys_its_site
    scenario = load_scenario(str(new_floor / "new_floor.yaml"), ["zigbee.profile=thesis_hall",
                                                                  "controller.feedback=fused"])
    assert not surveys_its_site(scenario)
    _, rows = run_rows(scenario)
    np.testing.assert_array_equal(rows, rows_of(new_floor / "new_floor_calibration.yaml"))


def test_a_fleet_is_calibrated_on_its_one_floor_robot_1s():
    from omniguide_cli import fleet
    from omniguide_core.localization.calibration import site_survey_rows
    scenarios = [fused_line("zigbee.profile=thesis_hall", f"seed={seed}") for seed in (1, 2)]
    robot_params = [run_rows(s)[0] for s in scenarios]
    own = [np.array(p["localizer"]["calibrated_readers"]) for p in robot_params]
    assert not np.array_equal(own[0], own[1])           # each seed alone: a site of its own
    fleet.calibrate_on_the_shared_site(scenarios, robot_params)
    shared = site_survey_rows(fleet.shared_emulator_params(robot_params)).ravel()
    for params in robot_params:
        np.testing.assert_array_equal(params["localizer"]["calibrated_readers"], shared)
        np.testing.assert_array_equal(params["ekf"]["calibrated_readers"], shared)
        for key in ("rssi_sigma_db", "shadowing_static_db", "shadowing_correlation_m"):   # and robot 1's field model
            assert params["localizer"][key] == params["ekf"][key] == robot_params[0]["ekf"][key] > 0.0
    np.testing.assert_array_equal(shared, own[0])       # robot 1's site

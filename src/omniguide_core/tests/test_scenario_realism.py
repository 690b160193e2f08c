"""The realism keys of a scenario (issue 14): ideal by default in every shipped scenario, the
profile's values unless a key says otherwise, seeded by the scenario's seed, handed to the graph's
nodes as the very draws the core uses, refused by the model runner, which cannot apply them."""
from __future__ import annotations

import numpy as np
import pytest

from omniguide_core.evaluation.runner import simulate
from omniguide_core.localization.radio import RssiEmulator
from omniguide_core.localization.radio_environment import radio_channel_of
from omniguide_core.platform.imperfections import FrictionPatch, imperfection_parameters, imperfections_from_parameters
from omniguide_core.platform.realism import THESIS_HALL
from omniguide_core.scenario.files import load_scenario
from omniguide_core.scenario.locations import list_scenarios
from omniguide_core.scenario.realism import (
    bridge_parameters,
    encoder_imperfections,
    encoder_rng,
    plant_imperfections,
    plant_realism,
    radio_channel,
    refuse_unapplied_realism,
    seeded_encoder_rng,
    simulator_parameters,
    zigbee_emulator_parameters,
)
from omniguide_core.scenario.schema import ScenarioError, scenario_from_dict, scenario_to_dict
from omniguide_core.sopc.encoder_errors import THESIS_HALL_ENCODERS, encoders_from_parameters

REALISM_PLANT_KEYS = ("profile", "radius_spread", "radius_bias", "gain_spread", "friction_spread", "motor_coulomb_nm",
                      "mount_angle_spread", "mount_radius_spread", "axle_yaw_spread", "rolling_resistance",
                      "roller_friction", "com_height_m", "dead_zone_v", "friction_patches", "encoder_noise_counts",
                      "encoder_max_rate_hz")
REALISM_ZIGBEE_KEYS = ("profile", "shadowing_correlation_m", "fast_fading_db", "reader_bias_db")


@pytest.mark.parametrize("name", list_scenarios())
def test_every_shipped_scenario_stays_ideal(name):
    scenario = load_scenario(name)
    assert plant_imperfections(scenario) is None
    assert encoder_imperfections(scenario.plant).is_ideal
    assert radio_channel(scenario) == (scenario.zigbee.shadowing_db, None)
    refuse_unapplied_realism(scenario, "here")                  # nothing to refuse
    document = scenario_to_dict(scenario)
    assert not set(document["plant"]) & set(REALISM_PLANT_KEYS)
    assert not set(document["zigbee"]) & set(REALISM_ZIGBEE_KEYS)


def test_a_profile_gives_its_values_and_a_key_overrides_one():
    scenario = load_scenario("experiment_line", ["plant.profile=thesis_hall", "plant.radius_spread=0.01",
                                                 "plant.friction_patches=[[0, 0, 1, 2, 0.3]]",
                                                 "plant.encoder_noise_counts=0", "zigbee.profile=thesis_hall",
                                                 "zigbee.fast_fading_db=0"])
    realism = plant_realism(scenario.plant)
    assert realism.radius_spread == 0.01 and realism.gain_spread == THESIS_HALL.gain_spread
    assert realism.friction_patches == (FrictionPatch(0.0, 0.0, 1.0, 2.0, 0.3),)
    encoders = encoder_imperfections(scenario.plant)
    assert encoders.noise_counts == 0.0 and encoders.max_count_rate_hz == THESIS_HALL_ENCODERS.max_count_rate_hz
    shadowing, environment = radio_channel(scenario)
    assert shadowing == 0.0 and environment.fast_fading_db == 0.0 and environment.fields[0].correlation_m == 3.0
    assert scenario_from_dict(scenario_to_dict(scenario)) == scenario          # the keys round-trip


def test_one_robot_per_seed():
    draw = {seed: plant_imperfections(load_scenario("experiment_line", ["plant.profile=thesis_hall", f"seed={seed}"]))
            for seed in (1, 2)}
    again = plant_imperfections(load_scenario("experiment_line", ["plant.profile=thesis_hall", "seed=1"]))
    assert draw[1] == again and draw[1] != draw[2]
    assert np.std(draw[1].radius_error) > 0.0


@pytest.mark.parametrize("override", ["plant.profile=hall", "plant.radius_spread=-0.01", "plant.radius_bias=0.6",
                                      "plant.friction_patches=[[0, 0, 1]]", "plant.friction_patches=[[0, 0, 1, 1, -0.1]]",
                                      "plant.encoder_max_rate_hz=0", "zigbee.profile=hall",
                                      "zigbee.shadowing_correlation_m=-1", "zigbee.reader_bias_db=[1]"])
def test_bad_realism_keys_are_refused_by_name(override):
    with pytest.raises(ScenarioError) as info:
        load_scenario("experiment_line", [override])
    assert info.value.key.startswith(override.split("=")[0])


def test_the_model_runner_refuses_realism_it_does_not_apply():
    for override in ("plant.profile=thesis_hall", "plant.dead_zone_v=0.2", "zigbee.reader_bias_db=1"):
        scenario = load_scenario("experiment_line", [override, "duration_s=1", "transient_s=0"])
        with pytest.raises(ScenarioError, match="model runner"):
            simulate(scenario)


# ------------------------------------------------------------------------------------------
# The graph's node parameters carry the same draws
# ------------------------------------------------------------------------------------------

def test_ideal_scenarios_give_the_nodes_their_ideal_defaults():
    scenario = load_scenario("experiment_line")
    assert imperfections_from_parameters(simulator_parameters(scenario)) is None
    assert simulator_parameters(scenario) == imperfection_parameters(None)
    assert encoders_from_parameters(bridge_parameters(scenario)).is_ideal
    assert zigbee_emulator_parameters(scenario) == {"shadowing_correlation_m": 0.0, "fast_fading_db": 0.0,
                                                     "reader_bias_db": [0.0]}


def test_the_simulator_parameters_rebuild_the_drawn_robot_exactly():
    scenario = load_scenario("experiment_line", ["plant.profile=thesis_hall", "plant.friction_patches=[[0, 0, 1, 2, 0.3]]"])
    parameters = simulator_parameters(scenario)
    assert imperfections_from_parameters(parameters) == plant_imperfections(scenario)
    assert parameters["friction_patches"] == [0.0, 0.0, 1.0, 2.0, 0.3]
    assert parameters["com_height_m"] == 0.4


def test_the_bridge_parameters_rebuild_the_encoders_and_their_jitter_stream():
    scenario = load_scenario("experiment_line", ["plant.profile=thesis_hall", "seed=7"])
    parameters = bridge_parameters(scenario)
    assert encoders_from_parameters(parameters) == encoder_imperfections(scenario.plant)
    assert parameters["seed"] == 7
    assert np.array_equal(seeded_encoder_rng(parameters["seed"]).standard_normal(8),
                          encoder_rng(scenario).standard_normal(8))


def test_the_emulator_parameters_rebuild_the_radio_floor_reading_for_reading():
    scenario = load_scenario("experiment_line", ["zigbee.profile=thesis_hall", "seed=3"])
    parameters = zigbee_emulator_parameters(scenario)
    readers = np.array(scenario.zigbee.readers)
    core_db, core_environment = radio_channel(scenario)
    node_db, node_environment = radio_channel_of(scenario.zigbee.shadowing_db, len(readers), scenario.seed,
                                                 parameters["shadowing_correlation_m"], parameters["fast_fading_db"],
                                                 parameters["reader_bias_db"])
    assert node_db == core_db == 0.0
    assert np.array_equal(node_environment.bias_db, core_environment.bias_db)

    def readings(shadowing_db, environment):
        emulator = RssiEmulator(readers, -50.0, 2.5, shadowing_db=shadowing_db, dropout_prob=0.05, outlier_prob=0.02,
                                rng=np.random.default_rng(scenario.seed), environment=environment)
        return [emulator.sample([0.1 * k, 2.0, 1.0]) for k in range(50)]

    assert readings(node_db, node_environment) == readings(core_db, core_environment)


"""Several tags on one reader network (omniguide_core.localization.tag_radios): tag 0 draws what
the one-tag emulator always drew, each tag's readings are its own whatever the interleaving, and
the radio floor is one object, the site's."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omniguide_core.localization.radio import RssiEmulator
from omniguide_core.localization.radio_environment import radio_channel_of
from omniguide_core.localization.reading_schedule import Outage, ReadingSchedule
from omniguide_core.localization.tag_radios import (
    LATE,
    NEW,
    RESEND,
    TagRadios,
    check_tags,
    ground_truth_topic,
    tag_seeds_of,
)
from omniguide_core.localization.validation import LocalizationError

READERS = np.array([[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74], [0.50, 3.00, 0.75]])
A, N = np.array([-48.0, -50.0, -52.0, -49.0]), np.array([2.2, 2.5, 2.8, 2.4])
RATES = [5.0, 5.0, 4.0, 5.0]
OUTAGES = [Outage(1, 1.0, 1.6)]
SEED = 7
STAMPS = 500                       # 5 s of 100 Hz ground truth
# The radio floor on, and every per-reading draw (shadowing left per reading is 0 with a field, so
# bias + fast fading + outliers + dropouts carry the randomness).
RADIO = dict(shadowing_db=4.0, correlation_m=3.0, fast_fading_db=2.0, bias_db=[1.0, -2.0, 0.5, 0.0])
EMISSION = dict(sensitivity_dbm=-94.0, dropout_prob=0.1, outlier_prob=0.05, outlier_db=20.0)


def radios(tags=("",), tag_seeds=(-1,), **radio) -> TagRadios:
    return TagRadios(READERS, A, N, tags=tags, tag_seeds=tag_seeds, seed=SEED, rates_hz=RATES, stagger=True,
                     outages=OUTAGES, tag_height=1.0, **{**RADIO, **radio}, **EMISSION)


def circle(k: int, centre=(3.0, 5.0), radius=0.8, phase=0.0) -> tuple[float, float]:
    a = phase + 0.125 * k * 0.01 / radius * 8.0
    return centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a)


def legacy(stamps, radio=RADIO) -> list:
    """Today's one-tag emulator node, step for step: schedule, radio_channel_of(seed), one
    RssiEmulator on default_rng(seed), a resent or late stamp drawing nothing."""
    per_reading, environment = radio_channel_of(radio["shadowing_db"], len(READERS), SEED, radio["correlation_m"],
                                                radio["fast_fading_db"], radio["bias_db"])
    schedule = ReadingSchedule(RATES, True, OUTAGES)
    emulator = RssiEmulator(READERS, A, N, shadowing_db=per_reading, rng=np.random.default_rng(SEED),
                            environment=environment, **EMISSION)
    out, last = [], None
    for t, (x, y) in stamps:
        if last is not None and t <= last:
            continue
        last = t
        due = schedule.due(t)
        if not due:
            continue
        samples = emulator.sample([x, y, 1.0])
        readings = [(i, float(samples[i][1])) for i in due if samples[i][1] is not None]
        if readings:
            out.append((t, readings))
    return out


def drive(tag, stamps) -> list:
    out = []
    for t, xy in stamps:
        step = tag.step(t, xy)
        if step.kind == NEW and step.readings:
            out.append((t, step.readings))
    return out


def trajectory(phase=0.0, resend_every=37):
    stamps = []
    for k in range(STAMPS):
        stamps.append((k * 0.01, circle(k, phase=phase)))
        if k % resend_every == 5:                        # a lockstep resend of the same period
            stamps.append((k * 0.01, circle(k, phase=phase)))
    return stamps


@pytest.mark.parametrize("radio", [RADIO, dict(shadowing_db=4.0, correlation_m=0.0, fast_fading_db=0.0, bias_db=[0.0])],
                         ids=["radio_floor", "ideal"])
def test_tag_0_of_a_fleet_draws_exactly_what_the_one_tag_emulator_drew(radio):
    stamps = trajectory()
    expected = legacy(stamps, radio)
    assert sum(len(r) for _, r in expected) > 80                 # ~25 x 4 readers, minus outage and dropouts
    fleet = radios(("robot_1", "robot_2"), **radio)
    single = radios(("",), **radio)
    assert drive(fleet[0], stamps) == expected
    assert drive(single[0], stamps) == expected


def test_each_tag_draws_its_own_readings_whatever_the_interleaving():
    stamps = trajectory()
    alone = drive(radios(("robot_1", "robot_2"))[1], stamps)
    fleet = radios(("robot_1", "robot_2"))
    other = trajectory(phase=2.0, resend_every=11)
    interleaved: list = []
    # tag 0's stamps in between tag 1's, some ahead of them, some behind (another robot's clock)
    for j, (t, xy) in enumerate(stamps):
        for t0, xy0 in other[3 * j:3 * j + 3]:
            fleet[0].step(t0 + 0.37, xy0)
        step = fleet[1].step(t, xy)
        if step.kind == NEW and step.readings:
            interleaved.append((t, step.readings))
    assert interleaved == alone
    same_path_tag_0 = drive(radios(("robot_1", "robot_2"))[0], stamps)
    assert [t for t, _ in alone] != [] and alone != same_path_tag_0          # another seed: other draws
    assert [r for _, rs in alone for _, r in rs] != [r for _, rs in same_path_tag_0 for _, r in rs]


def test_the_radio_floor_is_one_object_shared_by_every_tag():
    fleet = radios(("robot_1", "robot_2", "robot_3"))
    site = fleet.environment
    assert site is not None
    for tag in fleet:
        env = tag.emulator.environment
        assert env.fields == site.fields and all(a is b for a, b in zip(env.fields, site.fields))
        assert env.bias_db is site.bias_db
        assert env.fading_rng is not site.fading_rng                 # fast fading: drawn per tag
    assert len({id(tag.emulator.rng) for tag in fleet}) == 3
    assert len({id(tag.schedule) for tag in fleet}) == 3
    # the static part of a reading at one spot is the same for every tag
    spot = [2.0, 4.0, 1.0]
    assert np.array_equal(fleet[0].emulator.environment.static_offsets_db(spot),
                          fleet[2].emulator.environment.static_offsets_db(spot))


def test_tag_seeds_default_to_seed_plus_index_and_equal_seeds_draw_equal_readings():
    assert [t.seed for t in radios(("a", "b", "c"))] == [SEED, SEED + 1, SEED + 2]
    assert tag_seeds_of(3, 2, [10, -1]) == [10, 4]
    twins = radios(("a", "b"), tag_seeds=(5, 5))
    stamps = trajectory()
    assert drive(twins[0], stamps) == drive(twins[1], stamps)
    with pytest.raises(LocalizationError, match="one seed per tag"):
        tag_seeds_of(3, 2, [4])
    with pytest.raises(LocalizationError, match="3 seeds for 2 tags"):
        tag_seeds_of(3, 2, [1, 2, 3])
    with pytest.raises(LocalizationError, match=">= 0 or -1"):
        tag_seeds_of(3, 1, [-2])


def test_a_tag_rides_on_its_robots_ground_truth_and_names_are_checked():
    assert ground_truth_topic("") == "sim/ground_truth"
    assert ground_truth_topic("robot_1") == "/robot_1/sim/ground_truth"
    assert ground_truth_topic("/floor_2/robot_1/") == "/floor_2/robot_1/sim/ground_truth"
    assert [t.topic for t in radios(("", "robot_2"))] == ["sim/ground_truth", "/robot_2/sim/ground_truth"]
    check_tags(["", "robot_1", "/robot_2"])
    for bad in (["robot 1"], ["robot_1", "/robot_1"], ["", ""], ["1robot"]):
        with pytest.raises(ValueError):
            check_tags(bad)
    with pytest.raises(LocalizationError):
        radios(())


def test_a_resent_period_draws_nothing_and_a_late_one_is_ignored():
    tag = radios()[0]
    assert tag.step(0.0, (3.0, 5.0)).kind == NEW
    assert tag.step(0.0, (3.0, 5.0)).kind == RESEND
    assert tag.step(0.01, (3.0, 5.0)).kind == NEW
    assert tag.step(0.005, (3.0, 5.0)).kind == LATE
    assert tag.last_stamp == 0.01

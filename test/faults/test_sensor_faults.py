"""Sensor faults on the ROS-free core: each one detected (gate, reader monitor, encoder and slip
detectors) instead of poisoning the fused estimate.

The runs (omniguide_core.evaluation.fault_injection) are the graph's, period by period, with its nodes' core
pieces and its configuration: the experiment_via_points route (60 s, 7.8 m) on the core model,
the three readers of 2.3.3.6 with the site's true radio parameters (4 dB shadowing, 5 % dropouts,
2 % multipath), the EKF in tight mode with the calibration and noise settings of config/, wheel
speeds with 1.5 % scale errors and 0.1 rad/s noise. Seed 2, the scenario's. Every faulty run is
compared with its fault-free twin (same shadowing and wheel noise) and, for a lost reader, with
the run in which that reader is simply silent. Reader 1 is the one at (4.00, 6.80), nearest the route.

| fault injected | detected by | what held (measured, seed 2) |
|---|---|---|
| every reader silent 15-45 s | EKF status() | 'predict-only (zigbee timeout)' from 16.9 s to 45 s (timeout 2 s after the last reading), 'ok' again from 45.0 s; det P grows every period (x8.7 over the silence), heading variance every period, P_xx + P_yy x3.4 overall; error 0.06 -> 0.16 m; 10-15 s after the return rms 0.067 m, max 0.095 m (fault-free 0.075 m) |
| reader 1 stuck at its last reading from 10 s | ReaderHealth 'stuck' (10 equal readings in a row) | 242 of its 250 readings quarantined; fused rms 0.085 m = x0.81 the fault-free run (0.105 m), x1.10 the run with reader 1 silent (0.077 m), max 0.13 m. Gate alone: the stuck readings pass it, rms 0.261 m (x2.5) |
| reader 1 +20 dB from 10 s | ReaderHealth 'inconsistent' (median normalized innovation 5.7 > 2) | 233 of its 242 readings quarantined, the other 10 refused by the gate; fused rms 0.077 m = x0.74 fault-free, x1.00 reader silent |
| multipath: 5 s bursts every 10 s from 10 s, 30 % of readings +-20 dB | Mahalanobis gate (3 sigma) | 125 excursions, 132 readings gated (fault-free 14); no reader quarantined; fused rms 0.130 m = x1.24 fault-free, max 0.19 m |
| wheel slip (PyBullet plant): mu 0.8 -> 0.01 and full voltage for 1 s at 8 s and 18 s | WheelSlipDetector -> FAULT_FLAGS.WHEEL_SLIP (bridge); the same detector in the EKF (ekf node: on /wheel_cmd) -> PoseFilter.predict with the wheel motion withheld | flagged 0.04 s after each burst start, cleared 0.03 s after its end; 0 false alarms on this route and on the fault-free via-point route (also with a frozen channel); 200 slip periods in the EKF, 0 on both fault-free routes. Odometry +0.29 m and +0.26 m per burst, 0.64 m at 30 s (max 0.66 m). Fused: max 0.155 m (without slip handling 0.42 m; slip-free route 0.076 m), 9 s after each burst 0.052 and 0.143 m (0.236 and 0.278 m; slip-free 0.034 and 0.072 m), 0.120 m at 30 s (0.271 m; slip-free 0.065 m); no reader quarantined, no encoder flagged |
| QEP channel 1 frozen from 20 s | EncoderFreezeDetector -> FAULT_FLAGS.ENCODER_FROZEN (bridge) | latched at 20.19 s; odometry on the raw counts 2.35 m off at 60 s, on the other three wheels 0.022 m (healthy 0.0002 m) |

Slip: a symmetric slip (every wheel spinning in the commanded direction) keeps the wheel speeds
consistent with a rigid body, and a 0.3 m error moves an RSSI by 1-1.5 dB (0.3 sigma), so neither
the kinematic redundancy nor the readers tell the filter. The bridge's WheelSlipDetector
(omniguide_core.platform.wheel_slip) sees it all the same: the wheels spin up far faster than the voltages
can accelerate a rolling robot ((3.22) with the platform's reflected inertia, against a free
wheel's I_w in (3.10)); one wheel slipping alone also leaves a kinematic residual
(test_wheel_slip). The EKF runs the same detector on the wheel speeds and the commanded voltages
and, while it says slipping, predicts with the last rolling wheel speeds (the chassis on a
near-frictionless floor coasts) and grows its covariance by half the motion it withholds. Without
that, its covariance did not cover the jump and the readers pulled it back only at the rate that
covariance allowed; what is left is the error of the 40 ms before detection and of the grip speeds
themselves (the robot does not coast exactly), about 0.05-0.07 m above the slip-free route 9 s on.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from omniguide_core.evaluation.fault_injection import SlipBurst, encoder_run, fused_run, plant_route, scenario_route
from omniguide_core.localization.ekf import STATUS_OK, STATUS_ZIGBEE_TIMEOUT, PoseFilter
from omniguide_core.localization.fused_estimator import radio_site_from_config
from omniguide_core.localization.lagged_filter import LaggedPoseFilter
from omniguide_core.localization.reader_faults import BiasedReader, FaultSchedule, MultipathBursts, StuckReader
from omniguide_core.localization.reader_health import READER_INCONSISTENT, READER_STUCK, reader_label
from omniguide_core.localization.reading_schedule import Outage
from omniguide_core.platform.kinematics import wheel_speeds_from_body_twist
from omniguide_core.platform.params import RobotParams
from omniguide_core.scenario.schema import THESIS_READERS
from omniguide_core.sopc.encoder_monitor import EncoderFreezeDetector
from omniguide_core.sopc.registers import Fault, RegisterMap

REPO = Path(__file__).resolve().parents[2]
PARAMS = RobotParams()
SEED = 2                      # experiment_via_points' own seed
FAULTY = 1                    # the reader at (4.00, 6.80, 0.74), nearest the route
FAULT_START = 10.0
SETTLED = 5.0                 # metrics skip the first 5 s, as the scenario's transient_s
SILENCE_DET_GROWTH = (4.0, 20.0)   # det P over the 30 s silence: measured x8.75 on bdd678d/2026-12-20


@pytest.fixture(scope="module")
def route():
    return scenario_route("experiment_via_points", PARAMS)


@pytest.fixture(scope="module")
def site():
    return radio_site_from_config(REPO / "config", THESIS_READERS)


@pytest.fixture(scope="module")
def fault_free(route, site):
    return fused_run(route, site, PARAMS, seed=SEED)


@pytest.fixture(scope="module")
def reader_silent(route, site):
    """The best the filter can do without reader 1 from FAULT_START on."""
    return fused_run(route, site, PARAMS, FaultSchedule(outages=(Outage(FAULTY, FAULT_START, math.inf),)), seed=SEED)


def health(run, reader: int) -> dict:
    return run.status["readers"][reader_label(THESIS_READERS[reader])]


def report(name: str, **numbers) -> None:
    print(f"\n  {name}: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                     for k, v in numbers.items()))


# --------------------------------------------------------------------------------------------
# 1. ZigBee silent for 30 s
# --------------------------------------------------------------------------------------------

def test_zigbee_silence_predicts_only_grows_the_covariance_and_reconverges_within_10_s(route, site, fault_free):
    silence = (15.0, 45.0)
    run = fused_run(route, site, PARAMS, FaultSchedule(outages=(Outage(-1, *silence),)), seed=SEED)
    modes = np.array(run.modes)
    timeout = site.filter_config.zigbee_timeout
    last_reading_gap = 1.0 / site.rate_hz
    assert set(modes[run.between(SETTLED, silence[0])]) == {STATUS_OK}
    assert set(modes[run.between(silence[0] + timeout + last_reading_gap, silence[1])]) == {STATUS_ZIGBEE_TIMEOUT}
    first_timeout = float(run.t[np.argmax(modes == STATUS_ZIGBEE_TIMEOUT)])
    assert silence[0] + timeout - last_reading_gap <= first_timeout <= silence[0] + timeout + last_reading_gap
    assert set(modes[run.between(silence[1] + last_reading_gap, math.inf)]) == {STATUS_OK}

    P = run.covariance[run.between(*silence)]
    # det F = 1: with nothing fused every prediction multiplies det P by det(I + Q (F P F^T)^-1) > 1
    assert np.all(np.diff(np.linalg.det(P)) > 0.0)
    assert np.all(np.diff(P[:, 2, 2]) > 0.0)
    position_variance = P[:, 0, 0] + P[:, 1, 1]
    assert position_variance[-1] > 3.0 * position_variance[0]
    # README's x8.75 (seeded, deterministic): neither a filter that stops growing its uncertainty
    # nor one that inflates it far beyond the process noise's.
    det_growth = float(np.linalg.det(P[-1]) / np.linalg.det(P[0]))
    assert SILENCE_DET_GROWTH[0] < det_growth < SILENCE_DET_GROWTH[1], det_growth

    back = run.between(silence[1] + 10.0, math.inf)               # 10 s after the readings return
    rms_back, rms_free = run.rms(silence[1] + 10.0), fault_free.rms(silence[1] + 10.0)
    after = run.between(silence[1], math.inf)

    def error_at(t: float) -> float:
        return float(run.error[run.between(t - 0.01, t)][0])

    first_ok_after = float(run.t[after][np.argmax(modes[after] == STATUS_OK)])
    report("silence", first_timeout_s=first_timeout, first_ok_after_s=first_ok_after,
           det_growth=det_growth,
           variance_growth=float(position_variance[-1] / position_variance[0]),
           error_start_m=error_at(silence[0]), error_end_m=error_at(silence[1]), rms_10s_after_m=rms_back,
           max_10s_after_m=float(run.error[back].max()), fault_free_rms_m=rms_free)
    assert rms_back < 0.10 and run.error[back].max() < 0.15
    assert rms_back < 1.5 * rms_free


# --------------------------------------------------------------------------------------------
# 2.-3. One reader stuck, one reader biased
# --------------------------------------------------------------------------------------------

def test_stuck_reader_is_quarantined_and_costs_no_more_than_losing_it(route, site, fault_free, reader_silent):
    stuck = FaultSchedule(stuck=(StuckReader(FAULTY, FAULT_START, math.inf),))
    run = fused_run(route, site, PARAMS, stuck, seed=SEED)
    unguarded = fused_run(route, site, PARAMS, stuck, seed=SEED,
                          config=dataclasses.replace(site.filter_config, reader_quarantine=False))
    reports = round((route.t[-1] - FAULT_START) * site.rate_hz)   # a stuck reader reports at its rate
    counts = health(run, FAULTY)
    report("stuck reader", quarantined=counts[READER_STUCK], of=reports, rms_m=run.rms(SETTLED),
           fault_free_rms_m=fault_free.rms(SETTLED), silent_twin_rms_m=reader_silent.rms(SETTLED),
           unguarded_rms_m=unguarded.rms(SETTLED), max_m=float(run.error[route.t > SETTLED].max()))
    assert counts["state"] == READER_STUCK and counts["quarantines"] == 1
    assert counts[READER_STUCK] >= reports - 2 * site.filter_config.stuck_readings
    assert all(health(run, i)["quarantines"] == 0 for i in (0, 2))
    assert run.rms(SETTLED) < 1.2 * reader_silent.rms(SETTLED)
    assert run.rms(SETTLED) < 1.2 * fault_free.rms(SETTLED)
    assert run.error[route.t > SETTLED].max() < 0.2
    # the gate alone lets it through: a stuck reading is a few dB off, inside 3 sigma
    assert health(unguarded, FAULTY)["accepted"] > reports / 2
    assert unguarded.rms(SETTLED) > 2.0 * run.rms(SETTLED)


def test_biased_reader_is_quarantined_and_costs_no_more_than_losing_it(route, site, fault_free, reader_silent):
    run = fused_run(route, site, PARAMS, FaultSchedule(biased=(BiasedReader(FAULTY, FAULT_START, math.inf, 20.0),)),
                    seed=SEED)
    counts = health(run, FAULTY)
    readings = {name: h["accepted"] + h["gated"] for name, h in
                (("all", health(fault_free, FAULTY)), ("before", health(reader_silent, FAULTY)))}
    readings_after = readings["all"] - readings["before"]       # the same draws in every twin
    report("biased reader", quarantined=counts[READER_INCONSISTENT], of=readings_after, gated=counts["gated"],
           median_innovation=counts["median_innovation"], rms_m=run.rms(SETTLED),
           fault_free_rms_m=fault_free.rms(SETTLED), silent_twin_rms_m=reader_silent.rms(SETTLED))
    assert counts["state"] == READER_INCONSISTENT and counts["quarantines"] == 1
    assert counts[READER_INCONSISTENT] > 0.9 * readings_after
    assert counts["median_innovation"] > 3.0
    assert all(health(run, i)["quarantines"] == 0 for i in (0, 2))
    assert run.rms(SETTLED) < 1.2 * reader_silent.rms(SETTLED)
    assert run.rms(SETTLED) < 1.2 * fault_free.rms(SETTLED)
    assert run.error[route.t > SETTLED].max() < 0.2


def test_a_filter_whose_every_reading_is_refused_says_predict_only():
    """The lagged filter (the EKF node's) fuses each reading at its stamp by restoring an earlier
    state; refused readings must not restart the ZigBee timeout clock."""
    calibration = radio_site_from_config(REPO / "config", THESIS_READERS).calibrations[0]
    lagged = LaggedPoseFilter(PoseFilter(PARAMS, [2.0, 4.0, 0.0], np.eye(3) * 0.01), delay_s=0.1, history_s=3.0)
    for k in range(1000):                                   # 10 s at rest, the one reader stuck at -60 dBm
        t = k * 0.01
        lagged.step(t, np.zeros(4))
        if k % 20 == 0:
            lagged.add(t, lambda f, t=t: f.update_rssi(THESIS_READERS[0], calibration, -60.0, 4.0, 1.0, t))
    status = lagged.filter.status(9.99)
    assert status["readers"][reader_label(THESIS_READERS[0])]["state"] == READER_STUCK
    assert status["mode"] == STATUS_ZIGBEE_TIMEOUT
    assert status["zigbee_age"] > 7.0                     # the last fused reading was the 9th, at 1.6 s


# --------------------------------------------------------------------------------------------
# 4. Multipath bursts
# --------------------------------------------------------------------------------------------

def test_multipath_bursts_are_gated_and_counted(route, site, fault_free):
    bursts = MultipathBursts(FAULT_START, math.inf, every_s=10.0, burst_s=5.0, probability=0.3, magnitude_db=20.0)
    run = fused_run(route, site, PARAMS, FaultSchedule(multipath=(bursts,)), seed=SEED)
    gated, gated_free = run.status["rejected"]["rssi"], fault_free.status["rejected"]["rssi"]
    report("multipath", excursions=run.multipath_readings, gated=gated, fault_free_gated=gated_free,
           rms_m=run.rms(SETTLED), fault_free_rms_m=fault_free.rms(SETTLED),
           max_m=float(run.error[route.t > SETTLED].max()))
    assert run.multipath_readings > 80
    assert gated - gated_free > 0.8 * run.multipath_readings
    assert all(h["quarantines"] == 0 for h in run.status["readers"].values())   # random signs: the gate's job
    assert run.rms(SETTLED) < 1.5 * fault_free.rms(SETTLED)
    assert run.error[route.t > SETTLED].max() < 0.3


# --------------------------------------------------------------------------------------------
# 5. Wheel slip bursts in the PyBullet plant
# --------------------------------------------------------------------------------------------

def test_wheel_slip_bursts_are_flagged_and_the_ekf_withholding_the_wheels_stays_near_its_slip_free_twin(
        site, fault_free):
    """A 1.5 m circle inside the readers' triangle, open loop at the voltages of (0.15 m/s, 0.1 rad/s);
    each burst: floor mu 0.01 and every motor at full voltage in its commanded direction for 1 s.
    The bridge's chain flags each burst (FAULT_FLAGS.WHEEL_SLIP) and nothing else; the EKF's own
    detector (the ekf node's, on /wheel_cmd) withholds the wheel motion meanwhile. Compared with the
    same run without slip detection (the node without /wheel_cmd) and with the slip-free route."""
    volts = PARAMS.viscous_friction * wheel_speeds_from_body_twist((0.15, 0.0, 0.1), PARAMS) / PARAMS.motor_gain
    bursts = (SlipBurst(8.0, 9.0, 0.01), SlipBurst(18.0, 19.0, 0.01))
    slippery = plant_route(PARAMS, (3.07, 3.62, 0.0), volts, 30.0, bursts)
    run = fused_run(slippery, site, PARAMS, seed=SEED)
    unaware = fused_run(slippery, site, PARAMS, seed=SEED, slip_detection=False)
    slip_free = fused_run(plant_route(PARAMS, (3.07, 3.62, 0.0), volts, 30.0), site, PARAMS, seed=SEED)

    def at(t: float) -> int:
        return int(np.argmin(np.abs(run.t - t)))

    def after_bursts(r) -> tuple[list[float], list[float]]:
        """Per burst: the peak within 2 s of its end, the error 9 s after its end."""
        return ([float(r.error[r.between(b.t_start, b.t_end + 2.0)].max()) for b in bursts],
                [float(r.error[at(b.t_end + 9.0)]) for b in bursts])

    jumps = [float(run.odometry_error[at(b.t_end + 0.5)] - run.odometry_error[at(b.t_start - 0.1)]) for b in bursts]
    (peaks, later), (unaware_peaks, unaware_later) = after_bursts(run), after_bursts(unaware)
    twin_later = [float(slip_free.error[at(b.t_end + 9.0)]) for b in bursts]
    report("slip", odometry_jumps_m=[round(j, 3) for j in jumps], slip_periods=run.status["slip_periods"],
           fused_peaks_m=[round(p, 3) for p in peaks], unaware_peaks_m=[round(p, 3) for p in unaware_peaks],
           fused_9s_later_m=[round(v, 3) for v in later], unaware_9s_later_m=[round(v, 3) for v in unaware_later],
           slip_free_9s_later_m=[round(v, 3) for v in twin_later],
           fused_max_m=float(run.error.max()), unaware_max_m=float(unaware.error.max()),
           slip_free_max_m=float(slip_free.error.max()), odometry_max_m=float(run.odometry_error.max()),
           fused_end_m=float(run.error[-1]), unaware_end_m=float(unaware.error[-1]),
           slip_free_end_m=float(slip_free.error[-1]), odometry_end_m=float(run.odometry_error[-1]),
           fault_free_route_slip_periods=fault_free.status["slip_periods"])
    assert min(jumps) > 0.2                                      # dead reckoning drifts
    # flagged 0.04 s into each 1 s burst, cleared 0.03 s after it; nothing on fault-free routes
    assert 2 * 95 <= run.status["slip_periods"] <= 2 * 105
    assert slip_free.status["slip_periods"] == fault_free.status["slip_periods"] == 0
    assert unaware.status["slip_periods"] == 0
    assert run.error.max() < 0.2 and run.error.max() < 0.45 * unaware.error.max()
    assert all(v < 0.6 * u for v, u in zip(later, unaware_later))
    assert all(v < 0.16 for v in later)
    assert run.error[-1] < 0.5 * unaware.error[-1] and run.error[-1] < 0.25 * run.odometry_error[-1]
    assert slip_free.error.max() < 0.1                            # what is left is the slip's
    assert all(h["quarantines"] == 0 for h in run.status["readers"].values())

    bridge_chain = encoder_run(slippery, PARAMS)
    delays = [bridge_chain.slip_detected_after(b.t_start) for b in bursts]
    slipping_t = bridge_chain.t[bridge_chain.slipping]
    in_a_burst = np.array([any(b.t_start <= t <= b.t_end + 0.1 for b in bursts) for t in slipping_t])
    ends = [float(slipping_t[slipping_t <= b.t_end + 0.1].max() - b.t_end) for b in bursts]
    report("slip detector", detected_after_s=[round(d, 3) for d in delays], cleared_after_end_s=[round(e, 3) for e in ends],
           slip_starts=int(bridge_chain.slip_starts.sum()), slipping_outside_bursts=int(np.sum(~in_a_burst)))
    assert np.all(np.isnan(bridge_chain.detected_at))                   # slip is not a frozen encoder
    assert all(0.0 < round(d, 6) <= 0.04 for d in delays)
    assert bridge_chain.slip_starts.sum() == len(bursts) and in_a_burst.all()   # no false alarm
    assert all(-0.01 <= e <= 0.1 for e in ends)                          # not latched: ends with the burst


# --------------------------------------------------------------------------------------------
# 6. A frozen encoder channel
# --------------------------------------------------------------------------------------------

def test_frozen_encoder_channel_is_latched_and_the_odometry_falls_back_on_three_wheels(route):
    frozen_from = 20.0
    healthy = encoder_run(route, PARAMS)
    raw = encoder_run(route, PARAMS, FAULTY, frozen_from, repair=False)
    repaired = encoder_run(route, PARAMS, FAULTY, frozen_from)
    report("frozen encoder", detected_at_s=float(repaired.detected_at[FAULTY]),
           raw_odometry_error_end_m=float(raw.odometry_error[-1]),
           three_wheel_odometry_error_end_m=float(repaired.odometry_error[-1]),
           healthy_error_end_m=float(healthy.odometry_error[-1]))
    assert np.all(np.isnan(healthy.detected_at))
    assert healthy.slipping.sum() == repaired.slipping.sum() == 0        # neither is a slipping wheel
    assert frozen_from < repaired.detected_at[FAULTY] <= frozen_from + 0.3
    assert np.isnan(np.delete(repaired.detected_at, FAULTY)).all()
    assert raw.odometry_error[-1] > 1.0                           # a quarter of the wheels' information lost
    assert repaired.odometry_error.max() < 0.05
    # an undriven wheel is not judged; a frozen one is released as soon as it counts again
    detector = EncoderFreezeDetector(rate_hz=100.0)
    step = np.array([150, 100, 50, 100])                          # 150 - 100 + 50 - 100 = 0: rolling
    counts = np.zeros(4, dtype=np.int64)
    for k in range(60):
        counts = counts + step * np.array([1, 1, 1, 0 if 10 <= k < 55 else 1])
        volts = [5.0, 5.0, 5.0, 0.5 if k < 30 else 5.0]
        detector.update(counts, volts)
        assert detector.frozen[3] == (30 + detector.periods - 1 <= k < 55), k     # the 20th still, driven period
    # what the bridge latches when the detector reports a channel
    registers = RegisterMap()
    registers.set_fault(Fault.ENCODER_FROZEN)
    assert registers.read(registers.offset_of("FAULT_FLAGS")) == int(Fault.ENCODER_FROZEN) == 1 << 3

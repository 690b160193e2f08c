"""The SoPC motion controller of Chapter 4 (Altera Stratix FPGA + Nios II), as a bit-exact model.

The FPGA holds a user IP library on the Avalon-MM fabric (4.3): a clock divider (4.3.1), a
3-stage digital glitch filter on the encoder lines (4.3.2) and four 18-bit QEP counters
(4.3.3); the Nios II runs the 1 kHz control ISR, dead-reckons from the counters and drives four
12-bit AD7541 DACs (4.2, 4.4); a TCP socket (lwIP, 4.2) connects it to the PC. This module models
each piece so the simulator and the FPGA bridge node speak exactly what the hardware would:

* encoders: 300 ppr x 4 (quadrature) x 20:1 gearbox = 24000 counts per wheel revolution
  (thesis-notes "Encoders"); :func:`shaft_angle_to_counts`, :class:`QepCounter` (wraps modulo
  2^18, every 10.9 wheel revolutions), :class:`QepUnwrapper`, :func:`counts_to_wheel_angle`;
* :class:`GlitchFilter` and :class:`QuadratureDecoder` (the A/B lines, x4 decoding);
* :func:`clock_divider_frequency`, :func:`divider_for`;
* :class:`DacCodec` (volts <-> 12-bit codes);
* :class:`WheelVelocityEstimator` (speed from counts at the ISR rate);
* :class:`EncoderFreezeDetector` (a QEP channel that stopped counting: FAULT_FLAGS.ENCODER_FROZEN);
  FAULT_FLAGS.WHEEL_SLIP comes from :class:`omniguide_core.wheel_slip.WheelSlipDetector`;
* :class:`RegisterMap` (the Avalon-MM register file) and the TCP frame codec
  (:func:`decode_request`, :func:`handle_request`, ...).
"""
from __future__ import annotations

import enum
import math
import struct
from collections import deque
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .params import RobotParams

TWO_PI = 2.0 * math.pi
BASE_CLOCK_HZ = 50e6          # the Stratix board's quartz oscillator (4.3.1)
FILTER_CLOCK_HZ = 1e6         # Clock_filter and Clock_qep (4.3.2, 4.3.3)


class SopcError(ValueError):
    """Bad input to an SoPC model: NaN, out of range, wrong type. The message names what."""


def _require_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise SopcError(f"'{name}' must be an integer, got {type(value).__name__} {value!r}")
    return int(value)


def _require_finite(name: str, value: float | np.ndarray) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise SopcError(f"'{name}' must be finite (no NaN/inf), got {value!r}")
    return array


# ============================================================================================
# Encoders and the 18-bit QEP counters (2.2.2, 4.3.3)
# ============================================================================================

def counts_per_wheel_rev(params: RobotParams) -> int:
    """Encoder counts per wheel revolution: ppr x quadrature x gear = 300 x 4 x 20 = 24000."""
    return params.encoder_ppr * params.quadrature * params.gear_ratio


def shaft_angle_to_counts(angle_rad: float | np.ndarray, params: RobotParams) -> int | np.ndarray:
    """What the encoder reports for a wheel angle: floor(angle x counts_per_rev / 2 pi).

    A physical incremental encoder has whole counts only; a count changes when the shaft crosses
    its edge, so the count is the floor of the continuous angle in counts (negative angles
    included). ``angle_rad`` is the wheel angle (after the 20:1 gearbox), zero at power-up.
    Returns an int for a scalar and an int64 array for an array.
    """
    angle = _require_finite("angle_rad", angle_rad)
    counts = np.floor(angle * (counts_per_wheel_rev(params) / TWO_PI)).astype(np.int64)
    return int(counts) if counts.ndim == 0 else counts


def counts_to_wheel_angle(counts: int | np.ndarray, params: RobotParams) -> float | np.ndarray:
    """Wheel angle [rad] of an (unwrapped) count: counts x 2 pi / counts_per_rev."""
    angle = np.asarray(counts, dtype=float) * (TWO_PI / counts_per_wheel_rev(params))
    return float(angle) if angle.ndim == 0 else angle


class QepCounter:
    """The 18-bit up/down QEP counter register of 4.3.3: value in [0, 2^bits), wraps both ways."""

    def __init__(self, bits: int = 18, value: int = 0) -> None:
        bits = _require_int("bits", bits)
        if not 1 <= bits <= 32:
            raise SopcError(f"'bits' must be in [1, 32], got {bits}")
        self._modulus = 1 << bits
        self._bits = bits
        self._value = _require_int("value", value) % self._modulus

    @property
    def bits(self) -> int:
        return self._bits

    @property
    def value(self) -> int:
        """The register as the Nios II reads it, in [0, 2^bits)."""
        return self._value

    def count(self, increments: int | np.ndarray | Sequence[int]) -> int:
        """Apply one signed increment or a sequence of them (+1 up, -1 down); the new value."""
        steps = np.asarray(increments)
        if steps.dtype.kind not in "iu" or isinstance(increments, bool):
            raise SopcError(f"'increments' must be integers, got {increments!r}")
        self._value = (self._value + int(steps.sum(dtype=np.int64))) % self._modulus
        return self._value

    def load_count(self, true_count: int) -> int:
        """Set the register from an unbounded count (what 2^bits wrap-around leaves of it)."""
        self._value = _require_int("true_count", true_count) % self._modulus
        return self._value


class QepUnwrapper:
    """Turns successive raw ``bits``-wide counter readings into an unbounded count.

    Each reading is compared with the previous one; the change is taken as the value of
    (raw - previous) modulo 2^bits that lies in [-2^(bits-1), 2^(bits-1)). The result is exact
    across any number of wraps in both directions as long as the counter moves by less than
    2^(bits-1) = 131072 counts (5.5 wheel revolutions, 1.7 m of travel) between two reads.

    The first reading is taken as a signed (two's complement) value: the FPGA resets the counter
    to 0, so a first reading of 2^18 - 5 means -5. Pass ``initial_count`` to pin the count of the
    first reading instead.
    """

    def __init__(self, bits: int = 18, initial_count: int | None = None) -> None:
        bits = _require_int("bits", bits)
        if not 2 <= bits <= 32:
            raise SopcError(f"'bits' must be in [2, 32], got {bits}")
        self._bits = bits
        self._modulus = 1 << bits
        self._half = 1 << (bits - 1)
        self._initial_count = None if initial_count is None else _require_int("initial_count", initial_count)
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next reading is treated as a first reading."""
        self._last_raw: int | None = None
        self._count = 0

    @property
    def count(self) -> int:
        """The unbounded count after the last reading (0 before any)."""
        return self._count

    def update(self, raw: int) -> int:
        """Take one raw register reading in [0, 2^bits); return the unbounded count."""
        raw = _require_int("raw", raw)
        if not 0 <= raw < self._modulus:
            raise SopcError(f"'raw' must be in [0, {self._modulus}), got {raw}")
        if self._last_raw is None:
            self._count = self._first_count(raw)
        else:
            self._count += self.signed_change(self._last_raw, raw)
        self._last_raw = raw
        return self._count

    def signed_change(self, previous_raw: int, raw: int) -> int:
        """(raw - previous_raw) mod 2^bits, brought into [-2^(bits-1), 2^(bits-1))."""
        return ((raw - previous_raw + self._half) % self._modulus) - self._half

    def _first_count(self, raw: int) -> int:
        if self._initial_count is not None:
            return self._initial_count
        return raw - self._modulus if raw >= self._half else raw


# ============================================================================================
# Digital filter (4.3.2) and x4 quadrature decoding
# ============================================================================================

def _as_binary_samples(name: str, samples: np.ndarray | Sequence[int], channels: int) -> np.ndarray:
    array = np.asarray(samples)
    if channels == 1 and array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2 or array.shape[1] != channels:
        raise SopcError(f"'{name}' must have shape (n,{'' if channels == 1 else f' {channels}'}) "
                        f"for {channels} channel(s), got {array.shape}")
    if array.size and not np.all((array == 0) | (array == 1)):
        raise SopcError(f"'{name}' must hold logic levels 0/1 only")
    return array.astype(np.int8)


class GlitchFilter:
    """The digital filter of 4.3.2: a 3-stage delay line per encoder line, clocked at 1 MHz.

    The output takes a new level only once the last ``stages`` samples (the current one and the
    two before it) all agree; otherwise it holds. A pulse or gap shorter than ``stages`` samples
    (3 us at 1 MHz) never reaches the QEP counter; a real edge reaches it ``stages - 1`` samples
    late. That bounds the encoder rate the filter passes: each A/B level must last at least
    3 samples, i.e. at most 1e6 / 3 quadrature states per second per wheel = 87 rad/s at
    24000 counts/rev, far above the motors' speed.

    ``process`` takes samples of shape (n,) (one channel) or (n, channels), keeps its delay-line
    state between calls, and returns the filtered levels in the same shape.
    """

    def __init__(self, channels: int = 1, stages: int = 3, initial_level: int | Sequence[int] = 0) -> None:
        self._channels = _require_int("channels", channels)
        self._stages = _require_int("stages", stages)
        if self._channels < 1 or self._stages < 1:
            raise SopcError(f"'channels' and 'stages' must be >= 1, got {channels}, {stages}")
        self._initial = _as_binary_samples(
            "initial_level", np.broadcast_to(np.asarray(initial_level), (self._channels,))[None, :],
            self._channels)[0]
        self.reset()

    def reset(self) -> None:
        """Fill the delay line and the output with ``initial_level``."""
        self._history = np.repeat(self._initial[None, :], self._stages - 1, axis=0)
        self._output = self._initial.copy()

    def process(self, samples: np.ndarray | Sequence[int]) -> np.ndarray:
        """Filter a block of samples (one per filter-clock period); the filtered levels."""
        one_channel_input = np.asarray(samples).ndim == 1
        block = _as_binary_samples("samples", samples, self._channels)
        if block.shape[0] == 0:
            return block[:, 0] if one_channel_input else block
        padded = np.concatenate([self._history, block], axis=0)
        windows = np.lib.stride_tricks.sliding_window_view(padded, self._stages, axis=0)
        stable = np.all(windows == windows[..., :1], axis=-1)          # (n, channels)
        output = self._hold_last_stable(block, stable)
        self._history = padded[len(padded) - (self._stages - 1):]
        self._output = output[-1].copy()
        return output[:, 0] if one_channel_input else output

    def _hold_last_stable(self, block: np.ndarray, stable: np.ndarray) -> np.ndarray:
        # Index of the latest stable sample at or before each sample (-1: none yet in this block).
        rows = np.arange(len(block))[:, None]
        latest = np.maximum.accumulate(np.where(stable, rows, -1), axis=0)
        held = np.take_along_axis(block, np.maximum(latest, 0), axis=0)
        return np.where(latest >= 0, held, self._output[None, :]).astype(np.int8)


# Quadrature state s = 2 A + B. Counting up (A leads B): 00 -> 10 -> 11 -> 01 -> 00.
_GRAY_SEQUENCE = np.array([0, 2, 3, 1], dtype=np.int8)   # state for count mod 4
_STEP_TABLE = np.zeros((4, 4), dtype=np.int8)            # [previous state, state] -> increment
for _i in range(4):
    _STEP_TABLE[_GRAY_SEQUENCE[_i], _GRAY_SEQUENCE[(_i + 1) % 4]] = 1
    _STEP_TABLE[_GRAY_SEQUENCE[(_i + 1) % 4], _GRAY_SEQUENCE[_i]] = -1
_ILLEGAL_TABLE = np.zeros((4, 4), dtype=bool)            # both lines changed at once
for _s in range(4):
    _ILLEGAL_TABLE[_s, _s ^ 0b11] = True


def quadrature_from_counts(counts: np.ndarray | Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The A and B levels an encoder shows at the given counts (A leads B when counting up).

    Useful to synthesise encoder waveforms: sample a count trajectory at the filter clock and
    feed the result to :class:`GlitchFilter` and :class:`QuadratureDecoder`.
    """
    state = _GRAY_SEQUENCE[np.mod(np.asarray(counts, dtype=np.int64), 4)]
    return (state >> 1).astype(np.int8), (state & 1).astype(np.int8)


class QuadratureDecoder:
    """x4 quadrature decoding of the (filtered) A/B lines into count increments (4.3.3).

    Every edge of A or B is one count: +1 when A leads B, -1 when B leads A. A sample in which
    both lines changed is a lost step (the encoder outran the sampling); it adds no count and is
    tallied in ``illegal_transitions``.
    """

    def __init__(self, initial_a: int = 0, initial_b: int = 0) -> None:
        start = _as_binary_samples("initial level", [[initial_a, initial_b]], 2)[0]
        self._state = int(2 * start[0] + start[1])
        self.illegal_transitions = 0

    def decode(self, a: np.ndarray | Sequence[int], b: np.ndarray | Sequence[int]) -> np.ndarray:
        """Per-sample increments (-1, 0, +1) for the sample sequences ``a`` and ``b``."""
        a_array, b_array = np.asarray(a), np.asarray(b)
        if a_array.shape != b_array.shape or a_array.ndim != 1:
            raise SopcError(f"'a' and 'b' must be 1-D and of equal length, got {a_array.shape}, {b_array.shape}")
        lines = _as_binary_samples("a/b", np.stack([a_array, b_array], axis=1), 2)
        states = 2 * lines[:, 0] + lines[:, 1]
        previous = np.concatenate([[self._state], states[:-1]]).astype(np.int64)
        if len(states):
            self._state = int(states[-1])
        self.illegal_transitions += int(np.count_nonzero(_ILLEGAL_TABLE[previous, states]))
        return _STEP_TABLE[previous, states].astype(np.int64)


class QepModule:
    """One encoder channel of Fig. 4.4: glitch filter on A and B -> x4 decoder -> 18-bit counter."""

    def __init__(self, bits: int = 18, filter_enabled: bool = True,
                 initial_levels: tuple[int, int] = (0, 0)) -> None:
        # The counter powers up at 0 wherever the shaft is; initial_levels are the A/B lines then.
        self.filter = GlitchFilter(channels=2, initial_level=initial_levels)
        self.decoder = QuadratureDecoder(*initial_levels)
        self.counter = QepCounter(bits)
        self.filter_enabled = bool(filter_enabled)

    def process(self, a: np.ndarray | Sequence[int], b: np.ndarray | Sequence[int]) -> int:
        """Clock a block of A/B samples through the chain; the counter register afterwards."""
        lines = np.stack([np.asarray(a), np.asarray(b)], axis=1)
        if self.filter_enabled:
            lines = self.filter.process(lines)
        increments = self.decoder.decode(lines[:, 0], lines[:, 1])
        return self.counter.count(int(increments.sum()))


# ============================================================================================
# Clock divider (4.3.1)
# ============================================================================================

def clock_divider_frequency(N: int, base_hz: float = BASE_CLOCK_HZ) -> float:
    """(4.3.1): the divider's output f = base / (2 N) with a 50 % duty cycle (toggle every N)."""
    N = _require_int("N", N)
    if N < 1:
        raise SopcError(f"clock divider 'N' must be >= 1, got {N}")
    base = float(_require_finite("base_hz", base_hz))
    if base <= 0.0:
        raise SopcError(f"'base_hz' must be > 0, got {base_hz}")
    return base / (2.0 * N)


def divider_for(target_hz: float, base_hz: float = BASE_CLOCK_HZ) -> int:
    """The integer N whose output base / (2 N) is closest to ``target_hz`` (N = 25 for 1 MHz).

    Raises if the target needs N < 1, i.e. lies above the fastest output base / 2 (N = 1). The
    frequency actually produced is ``clock_divider_frequency(N, base_hz)``; it equals the target
    only when base / (2 target) is an integer.
    """
    target = float(_require_finite("target_hz", target_hz))
    base = float(_require_finite("base_hz", base_hz))
    if target <= 0.0 or base <= 0.0:
        raise SopcError(f"'target_hz' and 'base_hz' must be > 0, got {target_hz}, {base_hz}")
    ideal = base / (2.0 * target)
    if ideal < 1.0 - 1e-12:
        raise SopcError(f"{target_hz} Hz needs a divider N = {ideal:.3g} < 1: the fastest output of a "
                        f"{base_hz:g} Hz base clock is {base / 2.0:g} Hz (N = 1)")
    candidates = {max(1, math.floor(ideal)), max(1, math.ceil(ideal))}
    return min(sorted(candidates), key=lambda n: abs(base / (2.0 * n) - target))


def clock_divider_waveform(N: int, base_cycles: int) -> np.ndarray:
    """The divider's output level at each of ``base_cycles`` base-clock cycles (toggles every N)."""
    N = _require_int("N", N)
    cycles = _require_int("base_cycles", base_cycles)
    if N < 1 or cycles < 0:
        raise SopcError(f"need N >= 1 and base_cycles >= 0, got {N}, {cycles}")
    return ((np.arange(cycles) // N) % 2).astype(np.int8)


# ============================================================================================
# The AD7541 12-bit DAC (4.2)
# ============================================================================================

class DacCodec:
    """Volts <-> DAC codes for a bipolar ``bits``-bit DAC (AD7541, 12 bits) over ``span_v``.

    Offset binary, as a bipolar AD7541 is wired: code c gives v = v_min + c LSB with
    LSB = (v_max - v_min) / 2^bits, so 0 V is exactly code 2^(bits-1) (2048) on a symmetric span
    and the highest code is v_max - 1 LSB. For +-24 V, LSB = 11.7 mV.

    ``voltage_to_code`` rounds to the nearest code and clamps to [0, 2^bits - 1]; it flags
    ``saturated`` when the request lies outside ``span_v`` (requests in the top half-LSB below
    v_max are clamped to the top code without the flag). NaN/inf are refused.
    """

    def __init__(self, bits: int = 12, span_v: tuple[float, float] = (-24.0, 24.0)) -> None:
        bits = _require_int("bits", bits)
        if not 1 <= bits <= 24:
            raise SopcError(f"'bits' must be in [1, 24], got {bits}")
        span = _require_finite("span_v", span_v)
        if span.shape != (2,) or not span[0] < span[1]:
            raise SopcError(f"'span_v' must be (v_min, v_max) with v_min < v_max, got {span_v!r}")
        low, high = float(span[0]), float(span[1])
        self.bits = bits
        self.v_min, self.v_max = low, high
        self.max_code = (1 << bits) - 1
        self.lsb = (high - low) / (1 << bits)

    @property
    def zero_code(self) -> int:
        """The code nearest 0 V (the safe output; 2048 on a symmetric span)."""
        code, _ = self.voltage_to_code(min(max(0.0, self.v_min), self.v_max))
        return int(code)

    def voltage_to_code(self, voltage: float | np.ndarray) -> tuple[int | np.ndarray, bool | np.ndarray]:
        """(code, saturated) for a voltage [V] or an array of them."""
        volts = np.asarray(voltage, dtype=float)
        if not np.all(np.isfinite(volts)):
            raise SopcError(f"DAC 'voltage' must be finite, got {voltage!r}")
        saturated = (volts < self.v_min) | (volts > self.v_max)
        codes = np.clip(np.rint((volts - self.v_min) / self.lsb), 0, self.max_code).astype(np.int64)
        if codes.ndim == 0:
            return int(codes), bool(saturated)
        return codes, saturated

    def code_to_voltage(self, code: int | np.ndarray) -> float | np.ndarray:
        """The DAC's output [V] for a code in [0, 2^bits - 1]."""
        codes = np.asarray(code)
        if codes.dtype.kind not in "iu":
            raise SopcError(f"DAC 'code' must be an integer, got {code!r}")
        if np.any(codes < 0) or np.any(codes > self.max_code):
            raise SopcError(f"DAC 'code' must be in [0, {self.max_code}], got {code!r}")
        volts = self.v_min + codes.astype(float) * self.lsb
        return float(volts) if volts.ndim == 0 else volts


# ============================================================================================
# Wheel speed from counts at the ISR rate
# ============================================================================================

class WheelVelocityEstimator:
    """Wheel speeds [rad/s] from unwrapped counts sampled every ISR period: windowed difference.

    omega_k = (c_k - c_{k-N}) / (N T) x 2 pi / counts_per_rev, the mean speed over the last N
    periods (the same as a moving average of N one-sample differences).

    * Quantisation: a count sequence read from a floor()ed encoder is within one count of the
      true angle, so the error on any speed is below 2 pi / (counts_per_rev N T):
      0.26 rad/s for N = 1 at 1 kHz, 0.013 rad/s for the default N = 20.
    * Lag: the estimate is the mean over [t - N T, t], i.e. the speed at t - N T / 2: 10 ms for
      N = 20 at 1 kHz. Under a constant acceleration a, the estimate trails by a N T / 2.

    Until N + 1 readings have arrived the window is as long as the history (a first reading
    gives 0 rad/s).
    """

    def __init__(self, params: RobotParams, rate_hz: float = 1000.0, window: int = 20, wheels: int = 4) -> None:
        rate = float(_require_finite("rate_hz", rate_hz))
        if rate <= 0.0:
            raise SopcError(f"'rate_hz' must be > 0, got {rate_hz}")
        self._window = _require_int("window", window)
        self._wheels = _require_int("wheels", wheels)
        if self._window < 1 or self._wheels < 1:
            raise SopcError(f"'window' and 'wheels' must be >= 1, got {window}, {wheels}")
        self._period = 1.0 / rate
        self._radians_per_count = TWO_PI / counts_per_wheel_rev(params)
        self.reset()

    @property
    def resolution(self) -> float:
        """Speed of one count over the full window [rad/s]: the quantisation bound."""
        return self._radians_per_count / (self._window * self._period)

    @property
    def lag(self) -> float:
        """Delay of the estimate behind the true speed [s]: N T / 2."""
        return 0.5 * self._window * self._period

    def reset(self) -> None:
        self._history: deque[np.ndarray] = deque(maxlen=self._window + 1)

    def update(self, counts: np.ndarray | Sequence[int]) -> np.ndarray:
        """Take one reading of the unwrapped counts (one per wheel); the speed estimate."""
        reading = np.asarray(counts)
        if reading.shape != (self._wheels,) or reading.dtype.kind not in "iu":
            raise SopcError(f"'counts' must be {self._wheels} integers, got {counts!r}")
        self._history.append(reading.astype(np.int64))
        span = len(self._history) - 1
        if span == 0:
            return np.zeros(self._wheels)
        difference = (self._history[-1] - self._history[0]).astype(float)
        return difference * self._radians_per_count / (span * self._period)


# ============================================================================================
# A frozen encoder channel (FAULT_FLAGS.ENCODER_FROZEN)
# ============================================================================================

# The four wheels of (3.9) sit at delta + i 90 deg, so rows 0 + 2 and rows 1 + 3 of Q(delta) are both
# (0, 0, 2L): omega_0 - omega_1 + omega_2 - omega_3 = 0 for every body twist, and the counts of
# rolling wheels keep c_0 - c_1 + c_2 - c_3 constant. Any three channels predict the fourth.
WHEEL_REDUNDANCY_SIGNS = np.array([1, -1, 1, -1])


def predicted_by_the_others(values: np.ndarray) -> np.ndarray:
    """Per channel, the value (a count change, a wheel speed) the other three imply through the
    redundancy of the four wheels: x_i = -s_i sum_{j != i} s_j x_j."""
    s = WHEEL_REDUNDANCY_SIGNS
    values = np.asarray(values)
    return -s * (s @ values - s * values)


class EncoderFreezeDetector:
    """Finds a QEP channel that stopped counting while its wheel must be turning.

    A channel is frozen once, for ``window_s`` in a row, its count has not changed, its motor was
    driven with at least ``min_voltage`` [V] every period, and the other three channels predict
    (:func:`predicted_by_the_others`) at least ``min_counts`` counts of motion over that time. An
    energised motor turns its wheel, and wheels rolling together cannot leave one of them still:
    both say the count is wrong, not the wheel (a blocked wheel would look the same, and is a fault
    too). It stays frozen until its count moves again.

    ``min_counts`` = 40 is ten times what quantisation leaves in the prediction (one count per
    channel); below it the wheels barely move and a frozen count costs the odometry nothing.
    """

    def __init__(self, rate_hz: float, window_s: float = 0.2, min_counts: int = 40, min_voltage: float = 1.0,
                 wheels: int = 4) -> None:
        rate = float(_require_finite("rate_hz", rate_hz))
        if rate <= 0.0 or window_s <= 0.0 or min_counts < 1 or min_voltage <= 0.0 or wheels != 4:
            raise SopcError("EncoderFreezeDetector needs rate_hz, window_s, min_counts, min_voltage > 0 and 4 wheels")
        self.periods = max(1, math.ceil(window_s * rate - 1e-9))
        self.min_counts = int(min_counts)
        self.min_voltage = float(min_voltage)
        self.reset()

    def reset(self) -> None:
        self._last: np.ndarray | None = None
        self._still = np.zeros(4, dtype=np.int64)         # periods in a row without a count, driven
        self._predicted = np.zeros(4, dtype=np.int64)     # what the others say it should have counted meanwhile
        self.frozen = np.zeros(4, dtype=bool)

    def update(self, counts: np.ndarray | Sequence[int], volts: np.ndarray | Sequence[float]) -> list[int]:
        """One period: the unwrapped counts and the voltages driven during it; the channels that
        froze in this period."""
        reading = np.asarray(counts)
        if reading.shape != (4,) or reading.dtype.kind not in "iu":
            raise SopcError(f"'counts' must be 4 integers, got {counts!r}")
        driven = np.abs(_require_finite("volts", volts)) >= self.min_voltage
        reading = reading.astype(np.int64)
        if self._last is None:
            self._last = reading
            return []
        change = reading - self._last
        self._last = reading
        still = (change == 0) & driven
        self._still = np.where(still, self._still + 1, 0)
        self._predicted = np.where(still, self._predicted + predicted_by_the_others(change), 0)
        self.frozen &= change == 0
        newly = ~self.frozen & (self._still >= self.periods) & (np.abs(self._predicted) >= self.min_counts)
        self.frozen |= newly
        return np.flatnonzero(newly).tolist()

    def repair(self, omega: np.ndarray | Sequence[float]) -> np.ndarray:
        """Wheel speeds with a frozen channel replaced by what the other three imply (three wheels
        determine the body twist); unchanged unless exactly one channel is frozen."""
        omega = np.asarray(omega, dtype=float).copy()
        if np.count_nonzero(self.frozen) == 1:
            omega[self.frozen] = predicted_by_the_others(omega)[self.frozen]
        return omega


# ============================================================================================
# The Avalon-MM register map of the motion-control IP
# ============================================================================================

class ErrorCode(enum.IntEnum):
    """Status codes shared by :class:`RegisterError`, :class:`ProtocolError` and responses."""

    OK = 0
    BAD_MAGIC = 1            # frame does not start with b'OG'
    BAD_OP = 2               # op is neither 0x01 (read) nor 0x02 (write)
    BAD_LENGTH = 3           # frame length does not match the op (8 read, 12 write)
    UNALIGNED = 4            # offset not a multiple of 4
    OUT_OF_MAP = 5           # no register at that offset
    READ_ONLY = 6            # write to an RO register
    VALUE_TOO_WIDE = 7       # value does not fit in the register's width (or is negative)
    VALUE_OUT_OF_RANGE = 8   # fits, but the register refuses it (e.g. CLKDIV_N = 0)


class RegisterError(ValueError):
    """A register access the map refuses; ``code`` says why."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(f"{code.name}: {message}")
        self.code = code


class Access(enum.Enum):
    RO = "RO"     # read-only from the bus; the hardware side sets it
    RW = "RW"     # read/write
    W1C = "W1C"   # read; writing 1 to a bit clears it, 0 leaves it


class ControlBit(enum.IntFlag):
    ENABLE = 1 << 0          # drive the DACs; when clear they output 0 V
    FILTER_ENABLE = 1 << 1   # route the encoder lines through the glitch filter
    WATCHDOG_ENABLE = 1 << 2
    CLEAR_FAULTS = 1 << 3    # write 1: clear FAULT_FLAGS and restart the watchdog; reads 0


class StatusBit(enum.IntFlag):
    RUNNING = 1 << 0             # ENABLE set and the watchdog not tripped
    WATCHDOG_TRIPPED = 1 << 1
    DAC_SATURATED = 1 << 2       # any DAC's last command was outside the span (live)
    BRAKE = 1 << 3               # the fail-safe wheel brakes are applied (while the watchdog is tripped)


class Fault(enum.IntFlag):
    """FAULT_FLAGS bits, latched until CONTROL.CLEAR_FAULTS, except WHEEL_SLIP: set while a wheel
    slips and cleared once the wheels roll again (:meth:`RegisterMap.set_wheel_slip`)."""

    WATCHDOG = 1 << 0
    DAC_SATURATION = 1 << 1
    NAN_COMMAND = 1 << 2
    ENCODER_FROZEN = 1 << 3
    SIM_TIMEOUT = 1 << 4
    WHEEL_SLIP = 1 << 5


@dataclass(frozen=True)
class Register:
    name: str
    offset: int
    width: int
    access: Access
    reset: int
    description: str
    minimum: int = 0           # smallest value a write may set (RW registers)
    strobe_mask: int = 0       # bits that act on write and always read back 0

    @property
    def mask(self) -> int:
        return (1 << self.width) - 1


MAP_ID = 0x4F4D4E49          # 'OMNI'
MAP_VERSION = 0x00010200     # 1.2.0 (1.1 STATUS.BRAKE, 1.2 FAULT_FLAGS.WHEEL_SLIP): major << 16 | minor << 8 | patch
QEP_BITS = 18
DAC_BITS = 12


def _default_registers() -> tuple[Register, ...]:
    control_reset = int(ControlBit.FILTER_ENABLE | ControlBit.WATCHDOG_ENABLE)
    registers = [
        Register("ID", 0x00, 32, Access.RO, MAP_ID, "Constant 0x4F4D4E49, ASCII 'OMNI'"),
        Register("VERSION", 0x04, 32, Access.RO, MAP_VERSION, "Map version, major<<16 | minor<<8 | patch"),
        Register("CONTROL", 0x08, 4, Access.RW, control_reset,
                 "bit0 enable, bit1 filter enable, bit2 watchdog enable, bit3 clear faults (write 1, reads 0)",
                 strobe_mask=int(ControlBit.CLEAR_FAULTS)),
        Register("STATUS", 0x0C, 4, Access.RO, 0,
                 "bit0 running, bit1 watchdog tripped, bit2 any DAC saturated, bit3 brakes applied"),
    ]
    registers += [Register(f"QEP{i}", 0x10 + 4 * i, QEP_BITS, Access.RO, 0,
                           f"Wheel {i + 1} 18-bit up/down QEP counter (wraps)") for i in range(4)]
    registers += [Register(f"DAC{i}", 0x20 + 4 * i, DAC_BITS, Access.RW, 1 << (DAC_BITS - 1),
                           f"Wheel {i + 1} 12-bit DAC code, offset binary (2048 = 0 V)") for i in range(4)]
    registers += [
        Register("CLKDIV_N", 0x30, 16, Access.RW, 25, "Clock divider N: filter/QEP clock = 50 MHz / (2N)",
                 minimum=1),
        Register("ISR_PERIOD_US", 0x34, 16, Access.RW, 1000, "Control ISR period [us]", minimum=1),
        Register("WATCHDOG_TIMEOUT_MS", 0x38, 16, Access.RW, 100,
                 "DACs go to 0 V if no DAC write for this long [ms]", minimum=1),
        Register("FAULT_FLAGS", 0x3C, 6, Access.RO, 0,
                 "Latched: bit0 watchdog, bit1 DAC saturation, bit2 NaN command, bit3 encoder frozen, "
                 "bit4 sim timeout; cleared by CONTROL bit3. Live: bit5 wheel slip, while it lasts"),
        Register("REJECTED_COMMANDS", 0x40, 32, Access.RO, 0, "Commands refused (NaN, ...), saturating"),
    ]
    return tuple(registers)


DEFAULT_REGISTERS: tuple[Register, ...] = _default_registers()


def _check_register_layout(registers: Sequence[Register]) -> None:
    offsets = [r.offset for r in registers]
    if len(set(offsets)) != len(offsets) or len({r.name for r in registers}) != len(registers):
        raise SopcError("register offsets and names must be unique")
    for r in registers:
        if r.offset < 0 or r.offset % 4 or not 1 <= r.width <= 32 or not 0 <= r.reset <= r.mask:
            raise SopcError(f"register {r.name}: offset must be 4-aligned, width in [1, 32], reset within width")


class RegisterMap:
    """The motion-control IP's Avalon-MM slave: 32-bit registers at byte offsets.

    Bus side (the Nios II, the TCP protocol): :meth:`read` and :meth:`write`, which raise only
    :class:`RegisterError`, whatever they are given. Hardware side (the FPGA logic, or the bridge
    node standing in for it): :meth:`set_qep`, :meth:`set_fault`, :meth:`set_dac_saturated`,
    :meth:`increment_rejected`, :meth:`tick` (watchdog) and :meth:`dac_output_codes`.

    STATUS is computed, never stored: running = ENABLE and not watchdog-tripped. Every write to a
    DAC register feeds the watchdog; with WATCHDOG_ENABLE set, WATCHDOG_TIMEOUT_MS without one
    trips it, latches FAULT_FLAGS.WATCHDOG, holds the DAC outputs at 0 V and applies the wheel
    brakes (STATUS.BRAKE) until CLEAR_FAULTS.
    """

    def __init__(self, registers: Sequence[Register] = DEFAULT_REGISTERS) -> None:
        _check_register_layout(registers)
        self._registers = {r.offset: r for r in registers}
        self._by_name = {r.name: r for r in registers}
        self.reset()

    # ---- layout ---------------------------------------------------------------------------
    @property
    def registers(self) -> tuple[Register, ...]:
        return tuple(sorted(self._registers.values(), key=lambda r: r.offset))

    def offset_of(self, name: str) -> int:
        if name not in self._by_name:
            raise KeyError(f"no register named {name!r}")
        return self._by_name[name].offset

    def reset(self) -> None:
        """Power-on state: every register at its reset value, watchdog timer at zero."""
        self._values = {offset: r.reset for offset, r in self._registers.items()}
        self._dac_saturated = [False] * 4
        self._since_command_s = 0.0

    # ---- bus side ---------------------------------------------------------------------------
    def read(self, offset: int) -> int:
        """The 32-bit value at byte ``offset``."""
        register = self._register_at(offset)
        if register.name == "STATUS":
            return self._status()
        return self._values[register.offset] & ~register.strobe_mask

    def write(self, offset: int, value: int) -> None:
        """Write ``value`` at byte ``offset`` following the register's access rule."""
        register = self._register_at(offset)
        if register.access is Access.RO:
            raise RegisterError(ErrorCode.READ_ONLY, f"{register.name} at 0x{register.offset:02X} is read-only")
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise RegisterError(ErrorCode.VALUE_OUT_OF_RANGE,
                                f"{register.name}: value must be an integer, got {type(value).__name__}")
        value = int(value)
        if value < 0 or value > register.mask:
            raise RegisterError(ErrorCode.VALUE_TOO_WIDE,
                                f"{register.name}: {value} does not fit in {register.width} bits")
        if register.access is Access.W1C:
            self._values[register.offset] &= ~value
            return
        if value < register.minimum:
            raise RegisterError(ErrorCode.VALUE_OUT_OF_RANGE,
                                f"{register.name}: {value} is below the minimum {register.minimum}")
        self._values[register.offset] = value & ~register.strobe_mask
        if register.name == "CONTROL" and value & ControlBit.CLEAR_FAULTS:
            self._clear_faults()
        if register.name.startswith("DAC"):
            self._since_command_s = 0.0

    def _register_at(self, offset: int) -> Register:
        if isinstance(offset, bool) or not isinstance(offset, (int, np.integer)):
            raise RegisterError(ErrorCode.OUT_OF_MAP, f"offset must be an integer, got {type(offset).__name__}")
        offset = int(offset)
        if offset % 4:
            raise RegisterError(ErrorCode.UNALIGNED, f"offset 0x{offset:X} is not 32-bit aligned")
        if offset not in self._registers:
            raise RegisterError(ErrorCode.OUT_OF_MAP, f"no register at offset 0x{offset:X}")
        return self._registers[offset]

    def _status(self) -> int:
        faults = self.faults
        control = ControlBit(self._values[self.offset_of("CONTROL")])
        status = StatusBit(0)
        if Fault.WATCHDOG in faults:
            status |= StatusBit.WATCHDOG_TRIPPED | StatusBit.BRAKE
        elif ControlBit.ENABLE in control:
            status |= StatusBit.RUNNING
        if any(self._dac_saturated):
            status |= StatusBit.DAC_SATURATED
        return int(status)

    def _clear_faults(self) -> None:
        self._values[self.offset_of("FAULT_FLAGS")] = 0
        self._since_command_s = 0.0

    # ---- hardware side ------------------------------------------------------------------------
    @property
    def faults(self) -> Fault:
        return Fault(self._values[self.offset_of("FAULT_FLAGS")])

    @property
    def control(self) -> ControlBit:
        return ControlBit(self._values[self.offset_of("CONTROL")])

    def set_qep(self, index: int, raw: int) -> None:
        """Latch wheel ``index``'s counter (0..3); ``raw`` is reduced modulo 2^18 as the counter does."""
        index = self._wheel_index(index)
        self._values[self.offset_of(f"QEP{index}")] = _require_int("raw", raw) % (1 << QEP_BITS)

    def set_fault(self, fault: Fault) -> None:
        """Latch one or more fault bits in FAULT_FLAGS."""
        bits = _require_int("fault", fault)
        all_faults = sum(int(f) for f in Fault)
        if bits & ~all_faults:
            raise SopcError(f"'fault' has bits outside FAULT_FLAGS (0x{all_faults:02X}): 0x{bits:X}")
        self._values[self.offset_of("FAULT_FLAGS")] |= bits

    def set_wheel_slip(self, slipping: bool) -> None:
        """FAULT_FLAGS.WHEEL_SLIP follows the slip detector: a slip ends when the wheels roll again."""
        offset = self.offset_of("FAULT_FLAGS")
        if slipping:
            self._values[offset] |= int(Fault.WHEEL_SLIP)
        else:
            self._values[offset] &= ~int(Fault.WHEEL_SLIP)

    def set_dac_saturated(self, index: int, saturated: bool) -> None:
        """Report whether wheel ``index``'s last voltage command was clamped; latches the fault."""
        self._dac_saturated[self._wheel_index(index)] = bool(saturated)
        if saturated:
            self.set_fault(Fault.DAC_SATURATION)

    def increment_rejected(self) -> int:
        """Count one refused command (saturates at 2^32 - 1); the new count."""
        offset = self.offset_of("REJECTED_COMMANDS")
        self._values[offset] = min(self._values[offset] + 1, 0xFFFFFFFF)
        return self._values[offset]

    def tick(self, dt_s: float) -> bool:
        """Advance the watchdog by ``dt_s`` seconds; True if it is (now) tripped."""
        dt = float(_require_finite("dt_s", dt_s))
        if dt < 0.0:
            raise SopcError(f"'dt_s' must be >= 0, got {dt_s}")
        self._since_command_s += dt
        timeout_s = self._values[self.offset_of("WATCHDOG_TIMEOUT_MS")] * 1e-3
        if ControlBit.WATCHDOG_ENABLE in self.control and self._since_command_s > timeout_s:
            self.set_fault(Fault.WATCHDOG)
        return Fault.WATCHDOG in self.faults

    @property
    def brake_applied(self) -> bool:
        """The brake line: applied while the watchdog is tripped, released by CLEAR_FAULTS."""
        return bool(self._status() & StatusBit.BRAKE)

    def dac_output_codes(self) -> list[int]:
        """The codes the DACs actually drive: the registers while running, 0 V (midscale) otherwise."""
        running = bool(self._status() & StatusBit.RUNNING)
        midscale = 1 << (DAC_BITS - 1)
        return [self._values[self.offset_of(f"DAC{i}")] if running else midscale for i in range(4)]

    @staticmethod
    def _wheel_index(index: int) -> int:
        index = _require_int("index", index)
        if not 0 <= index < 4:
            raise SopcError(f"wheel 'index' must be in 0..3, got {index}")
        return index


def _markdown_cell(text: str) -> str:
    return text.replace("|", r"\|")


def register_table_markdown(registers: Sequence[Register] = DEFAULT_REGISTERS) -> str:
    """A markdown table of the register map, for the docs."""
    lines = ["| offset | name | width | access | reset | description |",
             "|---|---|---|---|---|---|"]
    for r in sorted(registers, key=lambda reg: reg.offset):
        lines.append(f"| 0x{r.offset:02X} | {r.name} | {r.width} | {r.access.value} | "
                     f"0x{r.reset:0{max(1, (r.width + 3) // 4)}X} | {_markdown_cell(r.description)} |")
    return "\n".join(lines) + "\n"


# ============================================================================================
# TCP register protocol (the lwIP socket of 4.2): frames only, no sockets
# ============================================================================================
#
# request  = b'OG' | op (u8: 0x01 read, 0x02 write) | seq (u8) | offset (u32 LE) [| value (u32 LE)]
# response = b'OG' | op | 0x80 (u8) | seq (u8) | status (u8, ErrorCode) | value (u32 LE)
#
# A read answers with the register's value; a write answers with the value read back after the
# write (so strobe bits show as 0). Errors answer with value 0. A request too short to carry op
# or seq is answered with op 0x80 and seq 0.

MAGIC = b"OG"
OP_READ = 0x01
OP_WRITE = 0x02
RESPONSE_FLAG = 0x80
READ_REQUEST_LENGTH = 8
WRITE_REQUEST_LENGTH = 12
RESPONSE_LENGTH = 9
_REQUEST_LENGTHS = {OP_READ: READ_REQUEST_LENGTH, OP_WRITE: WRITE_REQUEST_LENGTH}


class ProtocolError(ValueError):
    """A frame the codec refuses; ``code`` is the ErrorCode sent back."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(f"{code.name}: {message}")
        self.code = code


@dataclass(frozen=True)
class Request:
    op: int
    seq: int
    offset: int
    value: int | None = None


@dataclass(frozen=True)
class Response:
    op: int          # the request's op, without the 0x80 flag
    seq: int
    status: ErrorCode
    value: int


def encode_request(request: Request) -> bytes:
    """The bytes of a request frame."""
    fields_fit = 0 <= request.seq <= 0xFF and 0 <= request.offset <= 0xFFFFFFFF
    if request.op not in _REQUEST_LENGTHS or not fields_fit:
        raise ProtocolError(ErrorCode.BAD_OP, f"cannot encode {request!r}")
    frame = MAGIC + struct.pack("<BBI", request.op, request.seq, request.offset)
    if request.op == OP_WRITE:
        if request.value is None or not 0 <= request.value <= 0xFFFFFFFF:
            raise ProtocolError(ErrorCode.BAD_LENGTH, f"a write needs a uint32 value, got {request.value!r}")
        frame += struct.pack("<I", request.value)
    return frame


def request_frame_length(prefix: bytes) -> int | None:
    """Bytes a request starting with ``prefix`` occupies, or None until its op byte has arrived.

    For splitting a TCP byte stream into frames; raises ProtocolError for a bad magic or op.
    """
    head = bytes(prefix[:3])
    if head[:2] != MAGIC[:len(head[:2])]:
        raise ProtocolError(ErrorCode.BAD_MAGIC, f"frame starts with {head[:2]!r}, not {MAGIC!r}")
    if len(head) < 3:
        return None
    if head[2] not in _REQUEST_LENGTHS:
        raise ProtocolError(ErrorCode.BAD_OP, f"op 0x{head[2]:02X} is neither read (0x01) nor write (0x02)")
    return _REQUEST_LENGTHS[head[2]]


def decode_request(frame: bytes) -> Request:
    """Parse one complete request frame; ProtocolError (with its code) if it is malformed."""
    if not isinstance(frame, (bytes, bytearray, memoryview)):
        raise ProtocolError(ErrorCode.BAD_LENGTH, f"not a byte string: {type(frame).__name__}")
    frame = bytes(frame)
    if len(frame) >= 2 and frame[:2] != MAGIC:
        raise ProtocolError(ErrorCode.BAD_MAGIC, f"frame starts with {frame[:2]!r}, not {MAGIC!r}")
    if len(frame) < READ_REQUEST_LENGTH:
        raise ProtocolError(ErrorCode.BAD_LENGTH, f"{len(frame)} bytes is shorter than any request")
    op, seq, offset = struct.unpack_from("<BBI", frame, 2)
    if op not in _REQUEST_LENGTHS:
        raise ProtocolError(ErrorCode.BAD_OP, f"op 0x{op:02X} is neither read (0x01) nor write (0x02)")
    if len(frame) != _REQUEST_LENGTHS[op]:
        raise ProtocolError(ErrorCode.BAD_LENGTH,
                            f"op 0x{op:02X} needs {_REQUEST_LENGTHS[op]} bytes, got {len(frame)}")
    value = struct.unpack_from("<I", frame, 8)[0] if op == OP_WRITE else None
    return Request(op=op, seq=seq, offset=offset, value=value)


def encode_response(op: int, seq: int, status: ErrorCode, value: int = 0) -> bytes:
    """The bytes of a response frame (``op`` without the 0x80 flag)."""
    return MAGIC + struct.pack("<BBBI", (op | RESPONSE_FLAG) & 0xFF, seq & 0xFF, int(status), value & 0xFFFFFFFF)


def decode_response(frame: bytes) -> Response:
    """Parse a response frame (the PC side); ProtocolError if it is malformed."""
    frame = bytes(frame)
    if frame[:2] != MAGIC:
        raise ProtocolError(ErrorCode.BAD_MAGIC, f"response starts with {frame[:2]!r}")
    if len(frame) != RESPONSE_LENGTH:
        raise ProtocolError(ErrorCode.BAD_LENGTH, f"a response is {RESPONSE_LENGTH} bytes, got {len(frame)}")
    op, seq, status, value = struct.unpack_from("<BBBI", frame, 2)
    if not op & RESPONSE_FLAG or status not in {int(code) for code in ErrorCode}:
        raise ProtocolError(ErrorCode.BAD_OP, f"not a response: op 0x{op:02X}, status {status}")
    return Response(op=op & ~RESPONSE_FLAG, seq=seq, status=ErrorCode(status), value=value)


def handle_request(register_map: RegisterMap, frame: bytes) -> bytes:
    """Decode ``frame``, apply it to ``register_map`` and return the response bytes. Never raises
    for any byte string: every failure becomes a response with its ErrorCode."""
    raw = bytes(frame) if isinstance(frame, (bytes, bytearray, memoryview)) else b""
    op = raw[2] if len(raw) > 2 else 0
    seq = raw[3] if len(raw) > 3 else 0
    try:
        request = decode_request(raw)
        if request.op == OP_READ:
            return encode_response(op, seq, ErrorCode.OK, register_map.read(request.offset))
        register_map.write(request.offset, request.value)
        return encode_response(op, seq, ErrorCode.OK, register_map.read(request.offset))
    except (ProtocolError, RegisterError) as error:
        return encode_response(op, seq, error.code, 0)

"""The soft thread sensor: true thread lengths in, calibrated sensor readings out (one place).

Every one of the 24 rubber threads of each unit doubles as a length sensor (a stretchable
resistive/capacitive thread read by the controller).  The simulator knows the *true* lengths; a
learner only ever sees *readings*.  :meth:`SensorModel.apply` turns the former into the latter,
already calibrated to metres, by applying five effects **in this order** (``docs/sensors.md`` is
the human-readable version of this docstring):

1. **Slack.**  A thread shorter than its natural length l0 is unstrained: it hangs loose and its
   signal does not change, so it reads l0 (no information): ``max(length, l0)``.  This is a
   property of the transducer, not a noise, so it applies at every level, ``clean`` included.
2. **Rate-independent hysteresis.**  Rubber's loading and unloading curves differ (the thread's
   own stress-strain loop, ``simdata/data/rubber_thread.csv``, is ~12 % in load), so the reading
   lags the length depending on the direction of travel.  It is modelled by a play (backlash)
   operator per thread, of band width ``hysteresis`` x reading: the output stays put until the
   input has moved more than half the band away from it, then follows at that distance,
   ``y[k] = clip(y[k-1], x[k] - r[k], x[k] + r[k])`` with ``r[k] = hysteresis * x[k] / 2``.  The
   first sample initialises the operator at the input (``y[0] = x[0]``).  A ramp up then down
   therefore draws a loop of width ``hysteresis * reading``.  Default 1.5 %: printed and
   conductive-rubber strain sensors typically show 1-5 % full-scale hysteresis after
   pre-conditioning; 1.5 % is the optimistic end, for a characterised, calibrated thread.
3. **Slow drift.**  Rubber creeps and the electrode contact ages, so the calibration offset wanders:
   a per-thread gaussian random walk starting at zero on the first sample, with a standard
   deviation of ``drift_per_minute`` after one minute (per-sample step std
   ``drift_per_minute * sqrt(dt / 60)``, so it grows as the square root of time).  Default
   0.5 mm per minute: about 1 % of the natural length, a few times the white noise over an
   episode of tens of seconds -- large enough that a learner cannot trust absolute offsets
   forever, small enough that a periodic re-zero (as on the real robot) would remove it.
4. **White noise.**  Gaussian, independent per thread and per sample, standard deviation ``noise``.
   Default 0.3 mm: 0.6 % of l0, the order of an amplified resistive stretch sensor sampled at
   50 Hz without averaging.
5. **Quantisation.**  The reading is clipped to the sensing range ``[range_min, range_max]`` and, if
   ``bits > 0``, rounded to the nearest of ``2**bits`` evenly spaced levels over it (level spacing
   ``(range_max - range_min) / (2**bits - 1)``).  Default 10 bits (the ADC of a small
   microcontroller; 0.078 mm per level) over 0.05 m to 0.13 m: from l0 (nothing below it can be
   read, see 1) to the strut length L, which no thread between two nodes of a unit can usefully
   exceed.  ``bits = 0`` switches rounding off; the clip to the range always applies.

Named levels (:data:`SENSOR_LEVELS`, :func:`sensor_model`):

``clean``
    No noise, no hysteresis, no drift, no quantisation; slack and the range clip still apply.
``default``
    The numbers above.
``harsh``
    At least twice every default: 0.6 mm noise, 3 % hysteresis, 1.0 mm/min drift, 8 bits
    (a level spacing four times coarser).

Determinism: all randomness comes from the ``numpy.random.Generator`` passed to
:meth:`SensorModel.apply` (drift steps are drawn first, then the white noise), so the same
generator state always gives identical readings.  SI units throughout (m, s).
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from .params import GEOMETRY, MM

log = logging.getLogger(__name__)

MAX_BITS = 32


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """Error model of the soft thread length sensor (see the module docstring for each effect).

    Attributes
    ----------
    noise : float
        Standard deviation of the white gaussian noise, m (>= 0).
    hysteresis : float
        Play-operator band width as a fraction of the reading (0 <= hysteresis < 1).
    drift_per_minute : float
        Standard deviation of the per-thread random-walk drift after 60 s, m (>= 0).
    bits : int
        ADC resolution over ``[range_min, range_max]``; 0 switches quantisation off (0..32).
    range_min, range_max : float
        Sensing range, m; readings are clipped to it (0 <= range_min < range_max).
    """

    noise: float = 0.3 * MM
    hysteresis: float = 0.015
    drift_per_minute: float = 0.5 * MM
    bits: int = 10
    range_min: float = GEOMETRY.natural_length
    range_max: float = GEOMETRY.strut_length

    def __post_init__(self) -> None:
        for name in ("noise", "hysteresis", "drift_per_minute", "range_min", "range_max"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise ValueError(f"SensorModel.{name} must be a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise ValueError(f"SensorModel.{name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("noise", "drift_per_minute", "range_min"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"SensorModel.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.hysteresis < 1.0:
            raise ValueError(f"SensorModel.hysteresis must be a fraction in [0, 1), got {self.hysteresis!r}")
        if self.range_max <= self.range_min:
            raise ValueError(f"SensorModel.range_max ({self.range_max!r}) must exceed range_min ({self.range_min!r})")
        bits = self.bits
        if isinstance(bits, bool) or not isinstance(bits, (int, np.integer)):
            if isinstance(bits, (float, np.floating)) and float(bits).is_integer():
                bits = int(bits)
            else:
                raise ValueError(f"SensorModel.bits must be an integer, got {self.bits!r}")
        if not 0 <= int(bits) <= MAX_BITS:
            raise ValueError(f"SensorModel.bits must be in 0..{MAX_BITS} (0 = no quantisation), got {self.bits!r}")
        object.__setattr__(self, "bits", int(bits))

    @property
    def level_spacing(self) -> float:
        """Distance between two adjacent quantisation levels, m (0 when ``bits == 0``)."""
        if self.bits == 0:
            return 0.0
        return (self.range_max - self.range_min) / (2**self.bits - 1)

    def apply(self, lengths: np.ndarray, rate: float, rng: np.random.Generator | None,
              l0: float = GEOMETRY.natural_length) -> np.ndarray:
        """Sensor readings from true thread lengths.

        Parameters
        ----------
        lengths : (T, n_units, 24) float
            True thread lengths, m, sampled at ``rate``; any shape with time first works, every
            trailing index being an independent thread.
        rate : float
            Sampling rate, Hz (> 0).
        rng : numpy.random.Generator
            Source of the drift and noise; may be ``None`` only if the model draws nothing
            (``noise == drift_per_minute == 0``).
        l0 : float
            Natural length of the thread, m: a slack thread reads this.

        Returns
        -------
        (T, n_units, 24) float64
            Readings calibrated to length, m, in ``[range_min, range_max]``.
        """
        x = np.asarray(lengths, dtype=np.float64)
        if x.ndim < 1 or x.shape[0] == 0:
            raise ValueError(f"lengths must have a non-empty time axis first, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"lengths contain {int(np.count_nonzero(~np.isfinite(x)))} non-finite values")
        rate = float(rate)
        if not (math.isfinite(rate) and rate > 0.0):
            raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
        if not (math.isfinite(float(l0)) and l0 > 0.0):
            raise ValueError(f"l0 must be a positive length, got {l0!r}")
        needs_rng = self.noise > 0.0 or self.drift_per_minute > 0.0
        if needs_rng and not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator (numpy.random.default_rng(seed)), got {type(rng).__name__}")

        # 1. slack: an unstrained thread reads its natural length
        y = np.maximum(x, float(l0))
        # 2. play operator (rate-independent hysteresis), band width hysteresis * reading
        if self.hysteresis > 0.0:
            half = 0.5 * self.hysteresis
            out = np.empty_like(y)
            out[0] = y[0]
            prev = out[0]
            for k in range(1, y.shape[0]):
                r = half * y[k]
                prev = np.clip(prev, y[k] - r, y[k] + r)
                out[k] = prev
            y = out
        # 3. drift: a random walk starting at zero, std drift_per_minute after 60 s
        if self.drift_per_minute > 0.0 and y.shape[0] > 1:
            step = self.drift_per_minute * math.sqrt(1.0 / (rate * 60.0))
            steps = rng.normal(0.0, step, size=(y.shape[0] - 1,) + y.shape[1:])
            drift = np.concatenate([np.zeros((1,) + y.shape[1:]), np.cumsum(steps, axis=0)], axis=0)
            y = y + drift
        # 4. white noise
        if self.noise > 0.0:
            y = y + rng.normal(0.0, self.noise, size=y.shape)
        # 5. clip to the sensing range, then round to the ADC levels
        y = np.clip(y, self.range_min, self.range_max)
        if self.bits > 0:
            q = self.level_spacing
            y = self.range_min + np.rint((y - self.range_min) / q) * q
            y = np.clip(y, self.range_min, self.range_max)  # guard the top level against round-off
        return y

    def to_dict(self) -> dict:
        """Plain-JSON form: ``{"noise": ..., "hysteresis": ..., ...}`` (SI units)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SensorModel":
        """Inverse of :meth:`to_dict`; ``"level"`` and ``"imu"`` keys (as stored in ``info.json``) are ignored."""
        if not isinstance(d, dict):
            raise ValueError(f"sensor model must be a dict, got {type(d).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(names) - {"level", "imu"})
        if unknown:
            raise ValueError(f"unknown sensor model field(s) {unknown}; expected {names}")
        missing = [n for n in names if n not in d]
        if missing:
            raise ValueError(f"sensor model lacks field(s) {missing}")
        return cls(**{n: d[n] for n in names})


SENSOR_LEVELS: dict[str, SensorModel] = {
    "clean": SensorModel(noise=0.0, hysteresis=0.0, drift_per_minute=0.0, bits=0),
    "default": SensorModel(),
    "harsh": SensorModel(noise=0.6 * MM, hysteresis=0.03, drift_per_minute=1.0 * MM, bits=8),
}
"""The named sensor levels: ``clean`` (slack and range clip only), ``default``, ``harsh`` (>= 2x)."""


UNPLAY_THRESHOLD = 1.2 * MM
"""Default reversal threshold of :class:`PlayInverse`, m: four times the default white noise.
Chosen on training crawls only (``REC11``'s train and val splits, ``docs/sensors.md``): over
0.3-2 mm the slope of the 0.1 s changes of the compensated readings on the true lengths goes
0.98 -> 1.01 and their rms error falls as the threshold rises (fewer false reversals); at 1.2 mm
the shipped MLP's recognised node changes have a slope of 1.00 (0.946 uncompensated)."""


class PlayInverse:
    """Causal inverse of the sensor's hysteresis (step 2 of :meth:`SensorModel.apply`), per thread.

    The play operator lags the length by half its band, ``hysteresis * length / 2``, in the
    direction of travel: a rising thread reads ``x (1 - h/2)``, a falling one ``x (1 + h/2)``, and
    after a reversal the reading stands still until the length has crossed the band.  So the
    swing of every reading is short by the band at each reversal, and anything that integrates
    changes of the readings (a shape's stride, odometry) comes up short: a recogniser trained for
    node error does not undo it (it costs little node error), and a memoryless one cannot (which
    way the thread last moved is history).  This keeps that history as one direction ``d`` per
    thread: a Schmitt trigger on the reading, flipped when the reading has moved ``threshold``
    back from its extreme since the last flip (0 until the first move of that size, as the
    operator starts at its input), and returns ``reading / (1 - d h / 2)``.

    The length inside the band after a reversal is not observable (the reading stands still), so
    the estimate keeps the extreme there and jumps by the band when the reversal is detected: the
    stroke comes out whole, at the price of a band-sized error for the frames in between.
    Drift, noise and quantisation pass through unchanged (``threshold`` keeps noise from
    flipping ``d``; below ~3 noise std it flips on noise).

    Parameters
    ----------
    hysteresis : float
        Band width of the sensor being inverted, as a fraction (``SensorModel.hysteresis``: the
        calibration of the real thread).  0 returns the readings unchanged.
    threshold : float
        Reversal threshold, m (> 0; default :data:`UNPLAY_THRESHOLD`).

    Examples
    --------
    ``PlayInverse(0.015).apply(readings)`` for a recorded ``(T, n_units, 24)`` sequence, or
    ``inv.reset()`` then ``inv.step(reading)`` per frame: the same numbers.
    """

    def __init__(self, hysteresis: float, threshold: float = UNPLAY_THRESHOLD):
        for name, v in (("hysteresis", hysteresis), ("threshold", threshold)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not math.isfinite(float(v)):
                raise ValueError(f"PlayInverse.{name} must be a finite number, got {v!r}")
        if not 0.0 <= float(hysteresis) < 1.0:
            raise ValueError(f"PlayInverse.hysteresis must be a fraction in [0, 1), got {hysteresis!r}")
        if float(threshold) <= 0.0:
            raise ValueError(f"PlayInverse.threshold must be > 0 m, got {threshold!r}")
        self.hysteresis, self.threshold = float(hysteresis), float(threshold)
        self.reset()

    def reset(self) -> None:
        """Forget the directions (start of a sequence)."""
        self._d = self._ext = self._hi = self._lo = None

    def step(self, reading: np.ndarray) -> np.ndarray:
        """One frame: ``reading`` (any shape, one entry per thread), m; returns the estimate (float64)."""
        y = np.asarray(reading, dtype=float)
        if self.hysteresis == 0.0:
            return y.copy()
        if self._d is None:
            self._d = np.zeros(y.shape)
            self._ext, self._hi, self._lo = y.copy(), y.copy(), y.copy()
        d, ext, th = self._d, self._ext, self.threshold
        # undecided threads (no move of threshold yet) track both extremes
        np.maximum(self._hi, y, out=self._hi)
        np.minimum(self._lo, y, out=self._lo)
        rise, fall = d > 0, d < 0
        # a rise keeps its maximum, a fall its minimum; a move of threshold back flips the direction
        np.copyto(ext, np.maximum(ext, y), where=rise)
        np.copyto(ext, np.minimum(ext, y), where=fall)
        up = (fall & (y > ext + th)) | ((d == 0) & (y > self._lo + th))
        down = (rise & (y < ext - th)) | ((d == 0) & (y < self._hi - th))
        d[up], d[down] = 1.0, -1.0
        np.copyto(ext, y, where=up | down)
        return y / (1.0 - 0.5 * self.hysteresis * d)

    def apply(self, readings: np.ndarray) -> np.ndarray:
        """A whole sequence from a fresh state: ``readings`` (T, ...) -> (T, ...) float64; the state is reset after."""
        y = np.asarray(readings, dtype=float)
        if y.ndim < 1:
            raise ValueError(f"readings must have a time axis first, got shape {y.shape}")
        self.reset()
        out = np.empty_like(y)
        for k in range(len(y)):
            out[k] = self.step(y[k])
        self.reset()
        return out


DEG = math.pi / 180.0
"""One degree, rad."""
G0 = 9.80665
"""Standard gravity, m/s^2: the unit ``g`` of IMU datasheets (mg, +-16 g).  Not the simulated
world's gravity, ``simdata.robot.GRAVITY`` (MuJoCo's default 9.81)."""


@dataclasses.dataclass(frozen=True)
class ImuModel:
    """Error model of each unit's MEMS IMU (gyroscope + accelerometer), per axis.

    Modelled on a consumer 6-axis MEMS part of the Bosch BMI270 / TDK ICM-42688-P class, the kind
    small soft robots carry (figures from the BMI270 datasheet unless said otherwise):

    * **white noise**: density 0.007 deg/s/sqrt(Hz) (gyro) and 160 ug/sqrt(Hz) (accel); the
      standard deviation of a sample at output rate f is density * sqrt(f / 2) (the digital
      filter's bandwidth is half the output rate);
    * **turn-on bias**: constant per episode, per axis, gaussian with sd ``gyro_bias`` 0.2 deg/s
      (datasheet zero-rate offset +-0.5 deg/s, after soldering) and ``accel_bias`` 10 mg
      (offset +-20 mg);
    * **bias instability** as a random walk of the bias, sd ``*_bias_walk`` after one second
      (0.002 deg/s and 0.05 mg: some 10 deg/h and a few mg over a 10 min episode, the usual
      consumer-grade figures; the datasheet gives no Allan curve, so these are assumed);
    * **quantisation and range**: 16-bit output over the parts' widest ranges, +-2000 deg/s
      (LSB 0.061 deg/s) and +-16 g (LSB 0.49 mg), clipped to the range.  A robot that falls down
      a vertical shaft tumbles at up to 710 deg/s and hits the wall at up to 6.4 g (explore pipe
      seed 212, 2026-12-17); +-250 deg/s and +-4 g clipped every fall.

    The true signals are :meth:`simdata.robot.Robot.imu`: the IMU site's rotation and velocity
    change over each output period (its mean rate and specific force).  SI units inside: rad/s
    and m/s^2.
    """

    gyro_noise_density: float = 0.007 * DEG
    gyro_bias: float = 0.2 * DEG
    gyro_bias_walk: float = 0.002 * DEG
    gyro_range: float = 2000.0 * DEG
    accel_noise_density: float = 160e-6 * G0
    accel_bias: float = 10e-3 * G0
    accel_bias_walk: float = 0.05e-3 * G0
    accel_range: float = 16.0 * G0
    bits: int = 16

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise ValueError(f"ImuModel.{f.name} must be a finite number, got {v!r}")
            if v < 0:
                raise ValueError(f"ImuModel.{f.name} must be >= 0, got {v!r}")
        if self.gyro_range <= 0 or self.accel_range <= 0:
            raise ValueError("ImuModel ranges must be positive")
        if int(self.bits) != self.bits or not 0 <= self.bits <= MAX_BITS:
            raise ValueError(f"ImuModel.bits must be an integer in 0..{MAX_BITS}, got {self.bits!r}")

    def _channel(self, x, rate, rng, density, bias, walk, full_range):
        y = np.asarray(x, dtype=np.float64)
        T = y.shape[0]
        if bias > 0:
            y = y + rng.normal(0.0, bias, size=y.shape[1:])
        if walk > 0 and T > 1:
            steps = rng.normal(0.0, walk / math.sqrt(rate), size=(T - 1,) + y.shape[1:])
            y = y + np.concatenate([np.zeros((1,) + y.shape[1:]), np.cumsum(steps, axis=0)])
        if density > 0:
            y = y + rng.normal(0.0, density * math.sqrt(rate / 2.0), size=y.shape)
        y = np.clip(y, -full_range, full_range)
        if self.bits > 0:
            lsb = 2.0 * full_range / 2**self.bits
            y = np.clip(np.rint(y / lsb) * lsb, -full_range, full_range)
        return y

    def apply(self, gyro: np.ndarray, accel: np.ndarray, rate: float,
              rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray]:
        """IMU readings from the true signals.

        Parameters
        ----------
        gyro, accel : (T, n_units, 3) float
            True angular velocity (rad/s) and specific force (m/s^2) in the sensor frame.
        rate : float
            Output rate, Hz.
        rng : numpy.random.Generator
            Source of biases and noise (gyro first, then accel); ``None`` only for a noise-free model.

        Returns
        -------
        gyro, accel : (T, n_units, 3) float64
        """
        for name, a in (("gyro", gyro), ("accel", accel)):
            a = np.asarray(a)
            if a.ndim < 1 or a.shape[0] == 0 or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be a finite array with a non-empty time axis, got shape {a.shape}")
        if not (math.isfinite(float(rate)) and rate > 0):
            raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
        noisy = any(getattr(self, f) > 0 for f in ("gyro_noise_density", "gyro_bias", "gyro_bias_walk",
                                                    "accel_noise_density", "accel_bias", "accel_bias_walk"))
        if noisy and not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        g = self._channel(gyro, rate, rng, self.gyro_noise_density, self.gyro_bias, self.gyro_bias_walk,
                          self.gyro_range)
        a = self._channel(accel, rate, rng, self.accel_noise_density, self.accel_bias, self.accel_bias_walk,
                          self.accel_range)
        return g, a

    def noise_sd(self, rate: float) -> tuple[float, float]:
        """White-noise sd of one sample at ``rate`` Hz: (gyro rad/s, accel m/s^2)."""
        return self.gyro_noise_density * math.sqrt(rate / 2.0), self.accel_noise_density * math.sqrt(rate / 2.0)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


IMU_LEVELS: dict[str, ImuModel] = {
    "clean": ImuModel(gyro_noise_density=0.0, gyro_bias=0.0, gyro_bias_walk=0.0, accel_noise_density=0.0,
                      accel_bias=0.0, accel_bias_walk=0.0, bits=0),
    "default": ImuModel(),
    "harsh": ImuModel(gyro_noise_density=0.014 * DEG, gyro_bias=0.5 * DEG, gyro_bias_walk=0.005 * DEG,
                      accel_noise_density=320e-6 * G0, accel_bias=20e-3 * G0, accel_bias_walk=0.1e-3 * G0, bits=12),
}
"""IMU models under the thread sensor's level names: ``clean``, ``default``, ``harsh`` (>= 2x)."""


def imu_model(name: str) -> ImuModel:
    """Return the :class:`ImuModel` of a named sensor level (``clean``, ``default`` or ``harsh``)."""
    try:
        return IMU_LEVELS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown sensor level {name!r}; expected one of {sorted(IMU_LEVELS)}") from None


def sensor_model(name: str) -> SensorModel:
    """Return the :class:`SensorModel` of a named level (``clean``, ``default`` or ``harsh``)."""
    try:
        return SENSOR_LEVELS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown sensor level {name!r}; expected one of {sorted(SENSOR_LEVELS)}") from None

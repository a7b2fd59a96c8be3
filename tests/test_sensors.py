"""Soft thread sensor model (simdata.sensors)."""

import dataclasses

import numpy as np
import pytest

from simdata.params import GEOMETRY
from simdata.sensors import SENSOR_LEVELS, PlayInverse, SensorModel, sensor_model

L0 = GEOMETRY.natural_length
RATE = 50.0


def only(**kw):
    """The default model with every effect off except those given."""
    base = dict(noise=0.0, hysteresis=0.0, drift_per_minute=0.0, bits=0)
    base.update(kw)
    return dataclasses.replace(SensorModel(), **base)


def test_slack_reads_natural_length():
    x = np.full((10, 5, 24), 0.03)
    for name in SENSOR_LEVELS:
        y = sensor_model(name).apply(x, RATE, np.random.default_rng(0))
        assert y.shape == x.shape and y.dtype == np.float64
        if name == "clean":
            np.testing.assert_array_equal(y, L0)
    np.testing.assert_allclose(sensor_model("default").apply(x, RATE, np.random.default_rng(0)).mean(), L0, atol=3e-4)


def test_clean_is_clamped_max():
    rng = np.random.default_rng(1)
    x = rng.uniform(0.02, 0.16, size=(40, 5, 24))
    m = sensor_model("clean")
    y = m.apply(x, RATE, None)
    np.testing.assert_array_equal(y, np.clip(np.maximum(x, L0), m.range_min, m.range_max))


def test_default_noise_std():
    m = sensor_model("default")
    x = np.full((1, 2000, 24), 0.08)  # first sample: drift is zero, hysteresis inactive
    err = m.apply(x, RATE, np.random.default_rng(2)) - x
    assert abs(err.std() / 0.3e-3 - 1) < 0.15
    x = np.full((3000, 1, 24), 0.08)  # over time, drift off
    err = dataclasses.replace(m, drift_per_minute=0.0).apply(x, RATE, np.random.default_rng(3)) - x
    assert abs(err.std() / 0.3e-3 - 1) < 0.15


def test_hysteresis_loop_width():
    m = only(hysteresis=0.015)
    up = np.linspace(0.06, 0.11, 501)
    x = np.concatenate([up, up[::-1][1:]])[:, None]
    y = m.apply(x, RATE, None)[:, 0]
    k = 250  # x = 0.085 on the way up and down
    assert up[k] == pytest.approx(0.085)
    width = y[len(up) - 1 + (len(up) - 1 - k)] - y[k]
    assert width == pytest.approx(0.015 * 0.085, rel=0.02)
    assert y[0] == x[0, 0]  # operator starts at the input
    assert np.all(np.abs(y - x[:, 0]) <= 0.0075 * x[:, 0] + 1e-15)


def test_play_inverse_restores_the_stroke_the_hysteresis_takes():
    """Up and down strokes through the play operator come out short by the band at each
    reversal; the inverse gives them back whole (to the threshold's delay), streams as it
    batches, starts at the input and leaves a sensor without hysteresis alone."""
    m = only(hysteresis=0.015)
    t = np.arange(1000) / RATE
    x = (0.08 + 0.012 * np.abs(((t / 2.0) % 2.0) - 1.0) * 2.0 - 0.012)[:, None] * np.ones((1, 3))  # triangle, 2 s strokes
    y = m.apply(x, RATE, None)
    inv = PlayInverse(0.015, threshold=0.3e-3)
    z = inv.apply(y)
    np.testing.assert_array_equal(np.stack([inv.step(r) for r in y]), z)
    assert z[0, 0] == y[0, 0]  # no direction before the first move
    stroke = lambda a: np.ptp(a[300:, 0])  # noqa: E731
    assert stroke(y) < stroke(x) - 0.5 * 0.015 * 0.08  # the play operator shortens each stroke by ~ the band
    assert stroke(z) == pytest.approx(stroke(x), abs=2e-5)
    moving = np.abs(np.gradient(x[:, 0])) > 0
    late = np.arange(len(t)) > 300
    # away from the reversals (once the threshold is crossed) the length is recovered exactly
    err = np.abs(z[:, 0] - x[:, 0])[late & moving]
    assert np.median(err) < 1e-9 and err.max() < 0.015 * 0.095
    np.testing.assert_array_equal(PlayInverse(0.0).apply(y), y)
    with pytest.raises(ValueError, match="threshold"):
        PlayInverse(0.015, threshold=0.0)
    with pytest.raises(ValueError, match="hysteresis"):
        PlayInverse(1.2)


def test_drift_after_one_minute():
    m = only(drift_per_minute=0.5e-3)
    x = np.full((int(60 * RATE) + 1, 60, 24), 0.08)
    y = m.apply(x, RATE, np.random.default_rng(4))
    assert abs(np.std(y[-1] - x[-1]) / 0.5e-3 - 1) < 0.1
    np.testing.assert_array_equal(y[0], x[0])


def test_quantisation_levels():
    m = only(bits=10)
    q = (m.range_max - m.range_min) / (2**10 - 1)
    assert m.level_spacing == pytest.approx(q)
    x = np.linspace(0.0, 0.2, 20001)[:, None]
    y = m.apply(x, RATE, None)
    assert y.min() == m.range_min and y.max() == pytest.approx(m.range_max)
    levels = np.unique(y)
    np.testing.assert_allclose(np.diff(levels), q, rtol=1e-6)
    assert len(levels) == 2**10
    assert np.all(np.abs(y[:, 0] - np.clip(x[:, 0], m.range_min, m.range_max)) <= q / 2 + 1e-12)


def test_deterministic_for_seed():
    x = np.random.default_rng(5).uniform(0.05, 0.1, size=(100, 5, 24))
    m = sensor_model("harsh")
    a = m.apply(x, RATE, np.random.default_rng(7))
    b = m.apply(x, RATE, np.random.default_rng(7))
    c = m.apply(x, RATE, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_harsh_at_least_twice_default():
    d, h = sensor_model("default"), sensor_model("harsh")
    assert h.noise >= 2 * d.noise and h.hysteresis >= 2 * d.hysteresis
    assert h.drift_per_minute >= 2 * d.drift_per_minute
    assert h.level_spacing >= 2 * d.level_spacing and 0 < h.bits < d.bits
    c = sensor_model("clean")
    assert (c.noise, c.hysteresis, c.drift_per_minute, c.bits) == (0, 0, 0, 0)


@pytest.mark.parametrize("field,value", [("noise", -1e-3), ("noise", float("nan")), ("hysteresis", 1.5),
                                         ("hysteresis", -0.1), ("drift_per_minute", -1.0), ("bits", -1),
                                         ("bits", 2.5), ("bits", 64), ("range_max", 0.01), ("noise", "x")])
def test_bad_values_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        SensorModel(**{field: value})


def test_bad_inputs_rejected():
    m = sensor_model("default")
    with pytest.raises(ValueError, match="unknown sensor level"):
        sensor_model("noisy")
    with pytest.raises(ValueError, match="rate"):
        m.apply(np.full((3, 24), 0.08), 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="non-finite"):
        m.apply(np.full((3, 24), np.nan), RATE, np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        m.apply(np.full((3, 24), 0.08), RATE, 42)


def test_dict_round_trip():
    for m in SENSOR_LEVELS.values():
        d = m.to_dict()
        assert SensorModel.from_dict({**d, "level": "x"}) == m
    with pytest.raises(ValueError, match="unknown"):
        SensorModel.from_dict({**SensorModel().to_dict(), "gain": 1})
    with pytest.raises(ValueError, match="lacks"):
        SensorModel.from_dict({"noise": 0.0})


# --- the IMU -------------------------------------------------------------------------------------

def test_imu_model_noise_bias_and_quantisation():
    from simdata.sensors import IMU_LEVELS, imu_model

    imu = imu_model("default")
    T, rate = 4000, 50.0
    gyro = np.zeros((T, 5, 3))
    accel = np.broadcast_to([0.0, 0.0, 9.81], (T, 5, 3))
    g, a = imu.apply(gyro, accel, rate, np.random.default_rng(0))
    sd_g, sd_a = imu.noise_sd(rate)
    # white noise at the datasheet density (first differences remove bias and its slow walk)
    assert np.std(np.diff(g, axis=0)) / np.sqrt(2) == pytest.approx(sd_g, rel=0.15)
    assert np.std(np.diff(a, axis=0)) / np.sqrt(2) == pytest.approx(sd_a, rel=0.15)
    # a per-episode bias of the documented size
    assert 0.2 * imu.gyro_bias < np.std(g.mean(axis=0)) < 3 * imu.gyro_bias
    # quantised to the 16-bit LSB and clipped to range
    lsb = 2 * imu.gyro_range / 2**16
    np.testing.assert_allclose(g / lsb, np.rint(g / lsb), atol=1e-6)
    big, _ = imu.apply(np.full((3, 1, 3), 100.0), np.zeros((3, 1, 3)), rate, np.random.default_rng(1))
    assert big.max() <= imu.gyro_range
    # clean is exact, harsh is at least twice as noisy, same rng same readings
    g0, a0 = imu_model("clean").apply(gyro, accel, rate, None)
    np.testing.assert_array_equal(g0, gyro)
    assert IMU_LEVELS["harsh"].gyro_noise_density >= 2 * IMU_LEVELS["default"].gyro_noise_density
    g2, _ = imu.apply(gyro, accel, rate, np.random.default_rng(0))
    np.testing.assert_array_equal(g, g2)
    with pytest.raises(ValueError, match="finite"):
        imu.apply(np.full((2, 1, 3), np.nan), np.zeros((2, 1, 3)), rate, np.random.default_rng(0))


def test_default_sensor_levels_are_at_or_above_the_floor():
    """The defaults a reviewer relies on: lowering any below the documented floor must fail here."""
    from simdata.params import MM
    from simdata.sensors import imu_model

    d = sensor_model("default")
    assert d.noise >= 0.3 * MM and d.hysteresis >= 0.015 and d.drift_per_minute >= 0.5 * MM
    assert 0 < d.bits <= 10  # at most a 10-bit ADC
    imu = imu_model("default")
    deg = np.pi / 180
    assert imu.gyro_noise_density >= 0.007 * deg and imu.accel_noise_density >= 160e-6 * 9.80665
    assert imu.gyro_bias >= 0.2 * deg and imu.accel_bias >= 10e-3 * 9.80665 and 0 < imu.bits <= 16

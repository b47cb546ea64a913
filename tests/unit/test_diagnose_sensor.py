"""The coolant diagnosis with a coolant sensor lag: the sensed rate is the lagged heat flow.

With ``engine.thermal.coolant_sensor_tau_s`` > 0 the diagnosis compares the *sensed* coolant rate
with the model's heat flow through the same lag (and lags every basis alike); the model's heat
flows are evaluated at the de-lagged reading. Checked here: the de-lag inverts the plant's sensor
step, and the sensed rate of a lagged coolant equals the lag of its heat flow (the identity the
residual rests on).
"""

from __future__ import annotations

import numpy as np

TAU = "engine.thermal.coolant_sensor_tau_s"


def _sensed(th, coolant):
    from phevcal.physics import thermal as tm
    out, s = np.empty_like(coolant), coolant[0]
    for k, t in enumerate(coolant):
        s = float(tm.sensor_step(th, s, t, 1.0)) if k else t
        out[k] = s
    return out


def test_delag_inverts_the_plant_sensor_step():
    from phevcal.diagnose.physics_eval import delag_sensor
    from phevcal.vehicles import load_vehicle

    th = load_vehicle("paper_phev").with_updates({TAU: 9.0}).engine.thermal
    rng = np.random.default_rng(3)
    coolant = 20.0 + np.cumsum(rng.normal(0.05, 0.3, 300))
    sensed = _sensed(th, coolant)
    np.testing.assert_allclose(delag_sensor(sensed, 9.0, 1.0), coolant, atol=1e-9)
    assert np.max(np.abs(sensed - coolant)) > 0.5          # the lag is visible before
    np.testing.assert_array_equal(delag_sensor(sensed, 0.0, 1.0), sensed)


def test_sensed_rate_is_the_lagged_heat_flow():
    from phevcal.diagnose.residuals import TargetData, sensor_lag
    from phevcal.vehicles import load_vehicle

    th = load_vehicle("paper_phev").with_updates({TAU: 8.0}).engine.thermal
    rng = np.random.default_rng(5)
    q = rng.normal(2.0, 3.0, 400)                            # any heat flow (kW), C = 1 kJ/K
    coolant = 20.0 + np.r_[0.0, np.cumsum(q[1:])]
    sensed = _sensed(th, coolant)
    rate = np.r_[0.0, np.diff(sensed)]
    np.testing.assert_allclose(rate, sensor_lag(np.r_[0.0, q[1:]], 8.0, 1.0), atol=1e-9)
    assert np.max(np.abs(rate - np.r_[0.0, q[1:]])) > 1.0    # without the lag they differ
    # TargetData.filt = smoothing, then that lag (2-D: per column); no lag = smoothing only
    import pandas as pd
    fr = pd.DataFrame({"residual": np.zeros(10), "mask": np.ones(10)})
    td = TargetData("coolant", {"a": fr}, smooth_w=3, sensor_tau_s=8.0)
    x = rng.normal(size=(50, 2))
    np.testing.assert_allclose(td.filt(x)[:, 1], td.filt(x[:, 1]))
    td0 = TargetData("coolant", {"a": fr}, smooth_w=3)
    from phevcal.diagnose.residuals import smooth
    np.testing.assert_allclose(td0.filt(x[:, 0]), smooth(x[:, 0], 3))


def test_series_lag_is_the_plant_sensor_step_over_a_series():
    """physics.thermal.sensor_lag_series (used by calibrate and the diagnosis) equals stepping the
    plant's sensor_step from a settled reading, per column of a 2-D array; from_zero starts at 0."""
    from phevcal.physics.thermal import sensor_lag_series
    from phevcal.vehicles import load_vehicle

    th = load_vehicle("paper_phev").with_updates({TAU: 9.0}).engine.thermal
    rng = np.random.default_rng(5)
    cols = 20.0 + np.cumsum(rng.normal(0.05, 0.3, (200, 3)), axis=0)
    want = np.column_stack([_sensed(th, cols[:, j]) for j in range(3)])
    np.testing.assert_allclose(sensor_lag_series(cols, 9.0, 1.0), want, atol=1e-9)
    z = sensor_lag_series(cols[:, 0], 9.0, 1.0, from_zero=True)
    a = 1.0 - np.exp(-1.0 / 9.0)
    assert z[0] == a * cols[0, 0] and abs(z[-1] - want[-1, 0]) < abs(z[5] - want[5, 0])
    np.testing.assert_array_equal(sensor_lag_series(cols, 0.0, 1.0), cols)

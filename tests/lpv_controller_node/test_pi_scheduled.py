"""pi-scheduled: on a frozen plant it is the SIMC PI; a gain change moves the rate bumplessly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lpv_controller_node.control import PIGains
from lpv_controller_node.law import ControllerConfig, LawInput, PumpLimits
from lpv_controller_node.pi_scheduled import ScheduledPI
from map_interfaces.errors import ControllerConfigError

CONFIG = ControllerConfig(limits=PumpLimits(1e9))  # no saturation in these checks


def _inp(y: float, r: float, prev: float, K: float = 0.4, T: float = 220.0, tau: float = 18.0
         ) -> LawInput:
    return LawInput(0.0, y, r, K, T, tau, prev, CONFIG.limits, 1.0, 70.0)


@pytest.mark.parametrize("b", [1.0, 0.5, 0.0])
def test_on_a_frozen_plant_it_is_the_simc_pi(b: float) -> None:
    """With K, T, tau fixed the velocity form sums to the position-form PI with the SIMC gains of
    control.PIGains.simc (an independent implementation) for theta = tau + h/2."""
    K, T, tau = 0.4, 220.0, 18.0
    law = ScheduledPI(CONFIG, tau_c_factor=1.5, tau_c_min_s=10.0, setpoint_weight=b)
    theta = tau + 0.5
    simc = PIGains.simc(K, T, theta, max(1.5 * theta, 10.0))
    kp, ti = simc.kp_ml_per_h_per_mmhg, simc.ti_s
    assert law.gains(_inp(70.0, 70.0, 0.0)) == pytest.approx((kp, ti), rel=1e-12)
    rng = np.random.default_rng(1)
    y = 70.0 + np.cumsum(rng.normal(0.0, 0.3, 300))
    r = np.where(np.arange(300) < 50, 70.0, 80.0)
    prev, integral = 0.0, 0.0
    for k in range(300):
        prev = law.step(_inp(y[k], r[k], prev, K, T, tau)).rate_ml_per_h
        integral += r[k] - y[k]
        position = kp * ((b * (r[k] - 70.0) - (y[k] - 70.0)) - (b * (r[0] - 70.0) - (y[0] - 70.0))) \
            + kp / ti * integral
        assert prev == pytest.approx(position, rel=1e-9, abs=1e-9)


def test_a_gain_change_does_not_kick_the_rate() -> None:
    """At a step of the scheduled K (gains x 2) with a constant error the rate moves only by the
    integral increment kp_new h/ti e, where a position-form PI would jump by (kp_new - kp) e."""
    law = ScheduledPI(CONFIG)
    prev = 0.0
    for _ in range(20):
        prev = law.step(_inp(75.0, 80.0, prev, K=0.4)).rate_ml_per_h
    before = prev
    after = law.step(_inp(75.0, 80.0, prev, K=0.2)).rate_ml_per_h
    kp_new, ti_new = law.gains(_inp(75.0, 80.0, prev, K=0.2))
    assert after - before == pytest.approx(kp_new * 1.0 / ti_new * 5.0, rel=1e-12)
    kp_old, _ = law.gains(_inp(75.0, 80.0, prev, K=0.4))
    assert abs(after - before) < 0.1 * abs(kp_new - kp_old) * 5.0


def test_it_winds_up_nothing_at_the_pump_limit() -> None:
    """Velocity form from the delivered rate: after a long saturation the rate leaves the limit
    as soon as the error changes sign."""
    config = ControllerConfig(limits=PumpLimits(120.0))
    law = ScheduledPI(config)
    prev = 0.0
    for _ in range(600):  # far below the reference, pump at its maximum
        prev = config.limits.apply(law.step(_inp(72.0, 90.0, prev)).rate_ml_per_h, prev, 1.0)
    assert prev == 120.0
    out = config.limits.apply(law.step(_inp(91.0, 90.0, prev)).rate_ml_per_h, prev, 1.0)
    assert out < 120.0


def test_bad_knobs_name_the_field_and_non_finite_estimates_fall_back() -> None:
    for field, kw in (("tau_c_factor", {"tau_c_factor": 0.0}),
                      ("setpoint_weight", {"setpoint_weight": 1.5}),
                      ("tau_c_min_s", {"tau_c_min_s": -1.0})):
        with pytest.raises(ControllerConfigError, match=f"pi-scheduled.{field}"):
            ScheduledPI(CONFIG, **kw)  # type: ignore[arg-type]
    law = ScheduledPI(CONFIG)
    nominal = law.gains(_inp(70.0, 70.0, 0.0, K=0.5, T=250.0, tau=35.0))
    assert law.gains(_inp(70.0, 70.0, 0.0, K=math.nan, T=math.inf, tau=math.nan)) == nominal

"""The pump's own policy (map_patient_node.pump): whatever it is sent, its rate stays in limits."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from map_patient_node.pump import Pump, PumpPolicy


@given(st.lists(st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)), min_size=1,
                max_size=40))
def test_pump_rate_is_always_within_limits(commands: list[float | None]) -> None:
    pump = Pump(PumpPolicy(max_rate_ml_per_h=100.0, watchdog_s=3.0))
    for k, c in enumerate(commands):
        step = pump.step(float(k), c)
        assert 0.0 <= step.rate_ml_per_h <= 100.0

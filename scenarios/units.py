"""Unit conversions at the edges (one place per boundary)."""

from __future__ import annotations

#: 1 mmHg in pascal (conventional millimetre of mercury, 13.5951 g/cm^3 x 9.80665 m/s^2 x 1 mm).
MMHG_TO_PA = 133.322387415


def mmhg_to_pa(p_mmhg: float) -> float:
    """Pressure [mmHg] -> [Pa] (sensor_msgs/FluidPressure carries pascal, REP 103)."""
    return p_mmhg * MMHG_TO_PA


def pa_to_mmhg(p_pa: float) -> float:
    """Pressure [Pa] -> [mmHg]."""
    return p_pa / MMHG_TO_PA

"""Unit conversions at the wire (one place): MAP travels as ``sensor_msgs/FluidPressure`` in Pa."""

from __future__ import annotations

#: 1 mmHg in pascal (conventional millimetre of mercury, 13.5951 g/cm^3 x 9.80665 m/s^2 x 1 mm).
MMHG_TO_PA = 133.322387415


def pa_to_mmhg(p_pa: float) -> float:
    """Pressure [Pa] -> [mmHg]."""
    return p_pa / MMHG_TO_PA

"""Fault injection between the patient, its monitor, the pump and the controller (pure).

The injector sits where a bedside fault happens: between the true measurement and the sample the
controller receives (sensor faults), between the commanded and the delivered rate (pump faults)
and on the scheduling estimate. It is stateful (a dropped-out monitor re-sends its last sample, a
frozen one repeats the value it froze at), one injector per run. See
:class:`map_interfaces.scenario.FaultSpec` for the kinds.
"""

from __future__ import annotations

import math

from map_interfaces.errors import ScenarioError
from map_interfaces.scenario import FaultSpec
from map_interfaces.values import SchedulingParameters


class FaultInjector:
    """Applies a scenario's faults; with no faults every method is the identity."""

    def __init__(self, faults: list[FaultSpec], period_s: float) -> None:
        process = sorted({f.kind for f in faults if f.process_level})
        if process:
            raise ScenarioError(
                f"fault {', '.join(repr(k) for k in process)}: a process-level fault needs the "
                "three-process run (map-testbed run / map-testbed faults), not the in-process "
                "loop")
        self.faults = list(faults)
        self.period_s = period_s
        self._last_sample: tuple[float, float] | None = None
        self._frozen: dict[int, float] = {}

    def active_kinds(self, t_s: float) -> str:
        """The kinds active at ``t_s``, joined by ``|`` (empty when none)."""
        return "|".join(f.kind for f in self.faults if f.active(t_s))

    def sensor(self, t_s: float, map_mmhg: float) -> tuple[float, float]:
        """The sample the monitor delivers at ``t_s``: ``(stamp_s, map_mmhg)``."""
        stamp, value = t_s, map_mmhg
        dropout = False
        for i, f in enumerate(self.faults):
            if not f.active(t_s):
                continue
            if f.kind == "transducer_offset":
                value += f.offset_mmhg
            elif f.kind == "spike":
                phase = (t_s - f.start_s) % f.spike_interval_s
                if phase < 0.5 * self.period_s:
                    value += f.spike_mmhg
            elif f.kind == "nan_burst":
                value = math.nan
            elif f.kind == "frozen_value":
                frozen = self._frozen.setdefault(
                    i, self._last_sample[1] if self._last_sample is not None else value)
                value = frozen
            elif f.kind == "sensor_dropout":
                dropout = True
        if dropout and self._last_sample is not None:
            return self._last_sample
        self._last_sample = (stamp, value)
        return stamp, value

    def pump(self, t_s: float, commanded_ml_per_h: float) -> float:
        """The rate the pump actually delivers over the period starting at ``t_s``."""
        rate = commanded_ml_per_h
        for f in self.faults:
            if f.active(t_s) and f.kind == "pump_occlusion":
                rate *= f.delivered_fraction
        return rate

    def scheduling(self, t_s: float, rho_hat: SchedulingParameters) -> SchedulingParameters:
        """The scheduling estimate after any active ``scheduling_bias`` fault."""
        for f in self.faults:
            if f.active(t_s) and f.kind == "scheduling_bias":
                rho_hat = SchedulingParameters(rho_hat.K_mmhg_h_per_ml * f.K_scale, rho_hat.T_s,
                                               max(rho_hat.tau_s + f.tau_bias_s, 0.0))
        return rho_hat

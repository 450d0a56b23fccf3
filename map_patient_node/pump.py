"""The infusion pump's own safety policy (pure; the patient node hosts the pump).

The controller is not trusted to be there or to be right. Per control period the pump gets at
most one command (``rate_ml_per_h`` for ``[t_k, t_k + h)``) and decides what it delivers:

- a valid command (finite, >= 0) is clipped to the pump's own ``max_rate_ml_per_h`` (alarm
  ``pump_limit`` when clipped); a non-finite or negative one is refused (``invalid_command``)
  and counts as no command;
- a command stamped for an earlier step is ignored (``stale_command``): a rate is only valid for
  the period it was computed for;
- no command (controller silent, killed, restarting): the last commanded rate is held while the
  silence is at most ``watchdog_s`` of *sim* time, then the watchdog fires (alarm
  ``pump_watchdog``, high priority) and ``watchdog_action`` applies: ``safe_rate`` (**default**,
  ``safe_rate_ml_per_h`` = 20 ml/h, the same bedside choice as the controller's fallback),
  ``hold`` (keep the last rate) or ``stop`` (0). The first valid command afterwards is applied
  as given (alarm ``command_resumed``): a restarted controller re-synchronises from the
  delivered rate the pump reports (``pump/status``), so there is no jump;
- no actuation before a first valid command (rate 0);
- commands from an unexpected commander are never applied (``intruder_publisher``, raised by the
  adapter from its graph and identity checks); while one is present ``intruder_action`` applies:
  ``ignore`` (**default**: keep serving the expected controller), ``safe_rate`` or ``stop``.

All judgements are in sim time; nothing here depends on wall time or DDS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from map_interfaces.errors import PumpConfigError, check_choice, check_number
from map_interfaces.scenario import PumpSpec
from map_interfaces.values import ALARM_PRIORITY, AlarmPriority, PumpAlarmKind, PumpState

_DEFAULT = PumpSpec()  # the scenario file format is the one source of the defaults


@dataclass(frozen=True)
class PumpAlarm:
    t_s: float
    kind: PumpAlarmKind
    message: str

    @property
    def priority(self) -> AlarmPriority:
        return ALARM_PRIORITY[self.kind]


@dataclass(frozen=True)
class PumpPolicy:
    """The pump's limits, watchdog and intruder policy (``scenario.pump``, schema.PumpSpec)."""

    max_rate_ml_per_h: float = _DEFAULT.max_rate_ml_per_h
    watchdog_s: float = _DEFAULT.watchdog_s
    watchdog_action: str = _DEFAULT.watchdog_action
    safe_rate_ml_per_h: float = _DEFAULT.safe_rate_ml_per_h
    intruder_action: str = _DEFAULT.intruder_action

    def __post_init__(self) -> None:
        for name in ("max_rate_ml_per_h", "watchdog_s", "safe_rate_ml_per_h"):
            check_number(f"pump.{name}", getattr(self, name), lo=0.0, error=PumpConfigError)
        check_choice("pump.watchdog_action", self.watchdog_action, ("safe_rate", "hold", "stop"),
                     PumpConfigError)
        check_choice("pump.intruder_action", self.intruder_action, ("ignore", "safe_rate", "stop"),
                     PumpConfigError)

    @staticmethod
    def from_spec(spec: Any) -> PumpPolicy:
        """From the scenario's :class:`map_interfaces.scenario.PumpSpec`."""
        return PumpPolicy(spec.max_rate_ml_per_h, spec.watchdog_s, spec.watchdog_action,
                          spec.safe_rate_ml_per_h, spec.intruder_action)


@dataclass(frozen=True)
class PumpStep:
    """What the pump did over ``[t_s, t_s + h)`` (before any injected pump fault)."""

    t_s: float
    commanded_ml_per_h: float  # NaN = no valid command this step
    rate_ml_per_h: float
    state: PumpState
    alarms: tuple[PumpAlarm, ...] = ()


@dataclass
class Pump:
    """The pump's decision per period; see the module docstring."""

    policy: PumpPolicy = field(default_factory=PumpPolicy)
    last_command_t_s: float | None = None
    last_command_ml_per_h: float = 0.0
    watchdog_fired: bool = False
    intruder_present: bool = False
    _pending: list[PumpAlarm] = field(default_factory=list)
    _intruders: set[str] = field(default_factory=set)

    def stale_command(self, t_s: float, stamp_s: float) -> None:
        """A command for the period at ``stamp_s`` arrived at ``t_s``: ignored, alarmed."""
        self._pending.append(PumpAlarm(t_s, PumpAlarmKind.STALE_COMMAND,
                                       f"command for t = {stamp_s:g} s arrived at t = {t_s:g} s"))

    def intruder(self, t_s: float, who: str, key: str | None = None) -> bool:
        """Flag an unexpected commander ``who`` (alarm once per ``key``, default ``who``);
        True if new."""
        key = who if key is None else key
        if key in self._intruders:
            return False
        self._intruders.add(key)
        self._pending.append(PumpAlarm(t_s, PumpAlarmKind.INTRUDER_PUBLISHER,
                                       f"unexpected commander {who}: its commands are ignored"))
        return True

    def step(self, t_s: float, command_ml_per_h: float | None) -> PumpStep:
        """Decide the rate over ``[t_s, t_s + h)`` given this period's command (None = none)."""
        p = self.policy
        alarms, self._pending = self._pending, []
        cmd = command_ml_per_h
        if cmd is not None and (not math.isfinite(cmd) or cmd < 0):
            alarms.append(PumpAlarm(t_s, PumpAlarmKind.INVALID_COMMAND, f"command {cmd!r} ml/h"))
            cmd = None
        if cmd is not None:
            rate = min(cmd, p.max_rate_ml_per_h)
            if rate < cmd:
                alarms.append(PumpAlarm(t_s, PumpAlarmKind.PUMP_LIMIT,
                                        f"command {cmd:.1f} ml/h clipped to {rate:g} ml/h"))
            if self.watchdog_fired:
                alarms.append(PumpAlarm(t_s, PumpAlarmKind.COMMAND_RESUMED,
                                        f"valid command after {t_s - (self.last_command_t_s or 0):g}"
                                        " s of silence"))
                self.watchdog_fired = False
            self.last_command_t_s, self.last_command_ml_per_h = t_s, rate
            state = PumpState.COMMANDED
        elif self.last_command_t_s is None:
            rate, state = 0.0, PumpState.NOT_STARTED
        elif t_s - self.last_command_t_s <= p.watchdog_s:
            rate, state = self.last_command_ml_per_h, PumpState.HOLD
        else:
            if not self.watchdog_fired:
                self.watchdog_fired = True
                alarms.append(PumpAlarm(t_s, PumpAlarmKind.PUMP_WATCHDOG, (
                    f"no command for {t_s - self.last_command_t_s:g} s (> {p.watchdog_s:g} s): "
                    f"{p.watchdog_action}")))
            rate = {"safe_rate": min(p.safe_rate_ml_per_h, p.max_rate_ml_per_h),
                    "hold": self.last_command_ml_per_h, "stop": 0.0}[p.watchdog_action]
            state = PumpState.WATCHDOG
        if self.intruder_present and p.intruder_action != "ignore":
            rate = 0.0 if p.intruder_action == "stop" else min(p.safe_rate_ml_per_h,
                                                               p.max_rate_ml_per_h)
            state = PumpState.INTRUDER
        return PumpStep(t_s, math.nan if cmd is None else cmd, rate, state, tuple(alarms))

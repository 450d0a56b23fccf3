"""Rare harms of a trial: per-patient exposure, event counts and exact upper bounds on their rates.

A cohort of 200 patients shows medians; it cannot bound rare harms. With ``k`` events among ``n``
patients the exact (Clopper-Pearson) one-sided upper confidence bound on the event rate ``p`` is
the ``p`` at which ``P(X <= k) = 1 - confidence`` for ``X ~ Binomial(n, p)``, i.e. the
``confidence`` quantile of ``Beta(k + 1, n - k)`` (1 when ``k = n``). At ``k = 0`` and 95 % it is
``1 - 0.05^(1/n)``, about ``3/n`` (the rule of three).

The events (:data:`RARE_EVENTS`) are read from the per-patient metrics of
:func:`scenarios.studies.cohort.run_values` (all on the true MAP): any time below the hypotension
threshold (65 mmHg); more than 60 s below it (in total, not necessarily in one stretch); a MAP
peak above 100 mmHg; the pump at its maximum rate for more than 5 min in total; a safety fallback
(at least one row in FALLBACK mode). :func:`harm_values` adds the two per-patient quantities
``run_values`` does not have from ``compute_metrics``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.special import betaincinv

from lpv_controller_node.step import controller_config
from map_interfaces.scenario import Scenario
from map_interfaces.values import ControllerMode

CONFIDENCE = 0.95


@dataclass(frozen=True)
class RareEvent:
    """An event per patient: ``column`` of the per-patient metrics above ``threshold``."""

    name: str
    label: str
    column: str
    threshold: float


RARE_EVENTS = (
    RareEvent("below_65", "any time below 65 mmHg", "time_below_hypotension_s", 0.0),
    RareEvent("below_65_over_60s", "more than 60 s below 65 mmHg", "time_below_hypotension_s",
              60.0),
    RareEvent("peak_above_100", "a MAP peak above 100 mmHg", "map_max_mmhg", 100.0),
    RareEvent("saturated_over_5min", "pump at its maximum rate for more than 5 min",
              "time_at_max_rate_s", 300.0),
    RareEvent("fallback", "a safety fallback", "fallback_samples", 0.0),
)


def harm_values(series: Mapping[str, np.ndarray], scenario: Scenario) -> dict[str, float]:
    """``time_at_max_rate_s`` (rows at the pump's maximum rate, times the period) [s] and
    ``fallback_samples`` (rows in FALLBACK mode) of one run."""
    u_max = controller_config(scenario).limits.max_rate_ml_per_h
    rate = np.asarray(series["infusion_ml_per_h"], dtype=float)
    mode = np.asarray(series["mode"])
    return {"time_at_max_rate_s": float(np.sum(rate >= u_max) * scenario.control_period_s),
            "fallback_samples": float(np.sum(mode == ControllerMode.FALLBACK.value))}


def clopper_pearson_upper(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """Exact one-sided upper bound on a binomial rate with ``k`` events in ``n`` trials."""
    if n <= 0 or not 0 <= k <= n:
        raise ValueError(f"k={k!r}, n={n!r}: need 0 <= k <= n and n > 0")
    if k == n:
        return 1.0
    return float(betaincinv(k + 1, n - k, confidence))  # the Beta(k + 1, n - k) quantile


def rare_event_table(per_patient: pd.DataFrame, confidence: float = CONFIDENCE) -> pd.DataFrame:
    """Per scenario and controller, the count of patients with each event and its upper bound.

    Incomplete runs are left out (``n`` counts the complete ones); a patient whose metric is
    NaN does not count as an event.
    """
    rows = []
    done = per_patient[per_patient["complete"].astype(bool)]
    for (scenario, controller), group in done.groupby(["scenario", "controller"], sort=True):
        n = len(group)
        for event in RARE_EVENTS:
            values = group[event.column].to_numpy(dtype=float)
            k = int(np.sum(values > event.threshold))
            rows.append({"scenario": scenario, "controller": controller, "event": event.name,
                         "label": event.label, "patients": n, "events": k,
                         "rate": k / n if n else math.nan,
                         "upper_95": clopper_pearson_upper(k, n, confidence) if n else math.nan})
    return pd.DataFrame(rows, columns=["scenario", "controller", "event", "label", "patients",
                                       "events", "rate", "upper_95"])


def _percent(rate: float) -> str:
    """A rate in percent with two significant digits and no exponent."""
    v = 100.0 * rate
    return f"{v:.0f}" if v >= 10.0 else (f"{v:.1f}" if v >= 1.0 else f"{v:.2g}")


def rare_event_markdown(table: pd.DataFrame) -> str:
    """The table as Markdown: one row per scenario and controller, one column per event
    (``events (<= upper bound on the rate)``)."""
    head = "| scenario | controller | patients | " + " | ".join(e.label for e in RARE_EVENTS) + " |"
    lines = [head, "|" + "---|" * (3 + len(RARE_EVENTS))]
    for (scenario, controller), group in table.groupby(["scenario", "controller"], sort=True):
        cells = {r.event: f"{r.events} (<= {_percent(r.upper_95)} %)" for r in group.itertuples()}
        n = int(group["patients"].iloc[0])
        lines.append(f"| {scenario} | {controller} | {n} | "
                     + " | ".join(cells[e.name] for e in RARE_EVENTS) + " |")
    return "\n".join(lines) + "\n"

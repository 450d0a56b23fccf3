"""Pump-rate history used for the delayed input of (22)."""

from __future__ import annotations

import pytest

from map_patient_node.plant import PumpHistory


def test_lookup_right_continuous_and_zero_before() -> None:
    h = PumpHistory()
    h.append(0.0, 10.0)
    h.append(5.0, 20.0)
    assert h.rate_at(-1.0) == 0.0
    assert h.rate_at(0.0) == 10.0
    assert h.rate_at(4.999) == 10.0
    assert h.rate_at(5.0) == 20.0


def test_equal_rates_and_same_time_merge() -> None:
    h = PumpHistory()
    h.append(0.0, 10.0)
    h.append(1.0, 10.0)
    assert len(h) == 2
    h.append(2.0, 30.0)
    h.append(2.0, 10.0)  # replaces, then merges with the previous interval
    assert len(h) == 2 and h.rate_at(3.0) == 10.0
    with pytest.raises(ValueError):
        h.append(-1.0, 5.0)


def test_prune_keeps_lookups_exact() -> None:
    h = PumpHistory()
    for k in range(100):
        h.append(float(k), float(k % 7))
    h.prune(50.5)
    assert h.times_s[0] == 50.0
    assert all(h.rate_at(s) == float(int(s) % 7) for s in (50.5, 51.0, 75.2, 99.9))

"""The pure stamp buffer both nodes use: messages keyed by stamp, whole steps, no going back."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from map_interfaces.stamp_buffer import StampBuffer


def test_a_step_is_complete_only_when_every_stream_has_it() -> None:
    b = StampBuffer(("map", "step"))
    assert b.put("step", 2, "s2") and not b.complete(2)
    assert b.put("map", 2, "m2") and b.complete(2)
    assert b.complete(2, ("map",)) and not b.complete(1)
    assert b.pop("map", 2) == "m2" and b.pop("map", 2) is None


def test_advance_drops_old_steps_and_refuses_them_later() -> None:
    b = StampBuffer(("map",))
    for ns in (0, 1, 2, 3):
        b.put("map", ns, ns)
    b.advance(2)
    assert b.stamps("map") == [2, 3]
    assert not b.put("map", 1, "late") and b.stamps("map") == [2, 3]
    b.advance(1)  # never goes back
    assert not b.put("map", 1, "late")


@given(st.permutations(list(range(12))))
def test_arrival_order_does_not_matter(order: list[int]) -> None:
    b = StampBuffer(("a", "b"))
    for ns in order:
        b.put("a", ns, ("a", ns))
    for ns in reversed(order):
        b.put("b", ns, ("b", ns))
    taken = []
    for ns in range(12):
        assert b.complete(ns)
        taken.append((b.pop("a", ns), b.pop("b", ns)))
        b.advance(ns + 1)
    assert taken == [(("a", ns), ("b", ns)) for ns in range(12)]

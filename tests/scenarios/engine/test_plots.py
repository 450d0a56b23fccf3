"""Figure colours follow the law, whatever its display name (labels are display names)."""

from __future__ import annotations

from lpv_controller_node.registry import display_name
from scenarios.engine.plots import COLORS, label_color


def test_each_built_in_law_keeps_its_colour_under_its_display_name() -> None:
    for law, color in COLORS.items():
        assert label_color(f"{display_name(law)} (ros2-three-process)", 7) == color, law
        assert label_color(display_name(law), 7) == color, law


def test_an_unknown_law_gets_a_cycle_colour() -> None:
    assert label_color("PIDX (in-process)", 3) == "C3"  # not the PI's colour
    assert label_color("MINIMALPI (in-process)", 4) == "C4"

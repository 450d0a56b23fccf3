"""Scenario files: shipped ones load; invalid ones fail with one line naming the field."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from map_interfaces.errors import ScenarioError
from map_interfaces.scenario import load_scenario, parse_scenario, shipped_scenario_dirs

SCENARIO_DIR = shipped_scenario_dirs()[0]
SHIPPED = sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def test_paper_scenarios_are_shipped() -> None:
    for name in ("open_loop_step", "paper_tracking", "paper_disturbance_noise",
                 "paper_delay_underestimate"):
        assert name in SHIPPED


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_validate(name: str) -> None:
    s = load_scenario(name)
    assert s.n_steps * s.control_period_s == pytest.approx(s.duration_s)


def base() -> dict[str, object]:
    return yaml.safe_load((SCENARIO_DIR / "paper_tracking.yaml").read_text())


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"duration_s": -5}, "duration_s"),
        ({"controllers": [""]}, "controllers.0"),
        ({"controllers": []}, "controllers"),
        ({"reference": [{"t_s": 0, "map_mmhg": 70}, {"t_s": 500, "map_mmhg": 80},
                        {"t_s": 100, "map_mmhg": 90}]}, "reference"),
        ({"control_period_s": 0}, "control_period_s"),
        ({"duration_s": 10.5}, "<root>"),
        ({"noise": {"intensity_mmhg2_s": -1}}, "noise.intensity_mmhg2_s"),
        ({"patient": {"kind": "twin"}}, "patient.kind"),
        ({"unknown_field": 1}, "unknown_field"),
        ({"duration_s": float("nan")}, "duration_s"),
    ],
)
def test_invalid_scenarios_name_the_field(change: dict[str, object], field: str) -> None:
    doc = base()
    doc.update(change)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc, source="s.yaml")
    msg = str(err.value)
    assert "\n" not in msg
    assert f"field '{field}'" in msg, msg


def test_bad_yaml_and_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")


def test_profiles() -> None:
    s = load_scenario("paper_disturbance_noise")
    assert s.reference_at(0) == 70 and s.reference_at(119.9) == 70 and s.reference_at(120) == 85
    assert s.disturbance_at(899) == 0.0
    assert s.disturbance_at(1050) == pytest.approx(-5.0)  # half way down the hemorrhage ramp
    assert s.disturbance_at(1799) == pytest.approx(-10.0)


scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6)
docs = st.recursive(scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(
    st.sampled_from(["name", "duration_s", "reference", "t_s", "map_mmhg", "patient", "kind",
                     "noise", "controllers", "disturbances", "shape", "seed"]), c, max_size=5),
    max_leaves=25)


@settings(max_examples=300, deadline=None)
@given(doc=docs)
def test_loader_raises_only_scenario_error(doc: object) -> None:
    try:
        parse_scenario(doc)
    except ScenarioError as err:
        assert "\n" not in str(err)


def test_the_old_name_of_oracle_error_is_read_with_a_deprecation_message() -> None:
    base = {"name": "x", "duration_s": 10, "reference": [{"t_s": 0, "map_mmhg": 70}]}
    with pytest.warns(FutureWarning, match="'estimation' is deprecated: rename it to 'oracle_error'"):
        old = parse_scenario({**base, "estimation": {"tau_scale": 0.5}})
    assert old.oracle_error.tau_scale == 0.5
    assert old == parse_scenario({**base, "oracle_error": {"tau_scale": 0.5}})
    with pytest.raises(ScenarioError, match="give only 'oracle_error'"):
        parse_scenario({**base, "estimation": {}, "oracle_error": {}})
    with pytest.raises(ScenarioError, match="oracle_error.tau_scale"):
        with pytest.warns(FutureWarning):
            parse_scenario({**base, "estimation": {"tau_scale": -1}})

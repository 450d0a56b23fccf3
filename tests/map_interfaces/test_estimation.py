"""The estimator's settings (map_interfaces.estimation) and the scenario's ``scheduling`` section:
defaults, overrides, and one-line errors that name the field and the value."""

from __future__ import annotations

import pytest
import yaml

from map_interfaces.errors import EstimatorConfigError, MapTestbedConfigError, ScenarioError
from map_interfaces.estimation import EstimatorConfig
from map_interfaces.scenario import parse_scenario, shipped_scenario_dirs


def paper_tracking(**changes: object) -> dict[str, object]:
    doc = yaml.safe_load((shipped_scenario_dirs()[0] / "paper_tracking.yaml").read_text())
    doc.update(changes)
    return dict(doc)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"delay_step_s": 0.0}, "delay_step_s"),
    ({"delay_step_s": 0.1}, "delay_step_s"),  # 701 hypotheses
    ({"prior_T_s": float("nan")}, "prior_T_s"),
    ({"K_box_mmhg_h_per_ml": (1.0, 0.5)}, "K_box_mmhg_h_per_ml"),
    ({"T_limits_s": (0.0, 800.0)}, "T_limits_s[0]"),
    ({"max_gated_samples": -1}, "max_gated_samples"),
    ({"mix_every_n": 2.5}, "mix_every_n"),
    ({"disturbance_onset_probability": 0.9}, "disturbance_onset_probability"),
    ({"noise_memory_s": True}, "noise_memory_s"),
])
def test_bad_settings_name_the_field_and_the_value(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(EstimatorConfigError) as err:
        EstimatorConfig(**kwargs)  # type: ignore[arg-type]
    text = str(err.value)
    assert isinstance(err.value, MapTestbedConfigError)
    assert text.startswith(f"{field}:") and "got" in text and "\n" not in text, text


def test_delay_grid() -> None:
    assert EstimatorConfig().delay_grid_s == tuple(2.5 * i for i in range(29))
    assert EstimatorConfig(delay_step_s=3.0, delay_max_s=10.0).delay_grid_s == (0.0, 3.0, 6.0, 9.0)


def test_overrides_come_from_the_scenario_section() -> None:
    c = EstimatorConfig.from_overrides(2.0, 75.0, {"delay_step_s": 5.0, "T_box_s": [90, 450]})
    assert (c.sample_period_s, c.baseline_map_mmhg, c.delay_step_s, c.T_box_s) == \
        (2.0, 75.0, 5.0, (90, 450))
    with pytest.raises(EstimatorConfigError, match=r"^scheduling\.estimator\.delay_step_s: "):
        EstimatorConfig.from_overrides(1.0, 70.0, {"delay_step_s": -1})
    with pytest.raises(EstimatorConfigError, match=r"^scheduling\.estimator\.no_such: not a "):
        EstimatorConfig.from_overrides(1.0, 70.0, {"no_such": 1})
    with pytest.raises(EstimatorConfigError, match=r"^scheduling\.estimator\.sample_period_s: "):
        EstimatorConfig.from_overrides(1.0, 70.0, {"sample_period_s": 2.0})


def test_scheduling_section_defaults_to_the_oracle() -> None:
    s = parse_scenario(paper_tracking())
    assert s.scheduling.source == "oracle" and s.scheduling.estimator == {}
    s = parse_scenario(paper_tracking(scheduling={"source": "estimator",
                                                  "estimator": {"delay_step_s": 5.0}}))
    assert s.scheduling.source == "estimator" and s.scheduling.estimator == {"delay_step_s": 5.0}


@pytest.mark.parametrize(("section", "needle"), [
    ({"source": "kalman"}, "field 'scheduling.source'"),
    ({"estimator": {"delay_step_s": 0}}, "scheduling.estimator.delay_step_s: must be > 0, got 0"),
    ({"estimator": {"bogus": 1}}, "scheduling.estimator.bogus: not a setting"),
    ({"extra": 1}, "field 'scheduling.extra'"),
])
def test_bad_scheduling_sections_name_the_field(section: dict[str, object], needle: str) -> None:
    with pytest.raises(ScenarioError) as err:
        parse_scenario(paper_tracking(scheduling=section), source="s.yaml")
    assert needle in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_delay_scale_changes_are_validated() -> None:
    ok = paper_tracking(patient={"delay_scale_changes": [{"t_s": 100, "delay_scale": 2.0}]})
    assert parse_scenario(ok).patient.delay_scale_changes[0].delay_scale == 2.0
    for changes, field in (([{"t_s": 100, "delay_scale": 0}], "delay_scale_changes.0.delay_scale"),
                           ([{"t_s": 100, "delay_scale": 2}, {"t_s": 50, "delay_scale": 1}],
                            "patient.delay_scale_changes")):
        with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
            parse_scenario(paper_tracking(patient={"delay_scale_changes": changes}))

"""Synthesis configuration: every bad value is one SynthesisConfigError naming the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from gain_synthesis.config import load_config, parse_config
from map_interfaces.errors import MapTestbedConfigError, SynthesisConfigError


def test_config_errors_name_the_field() -> None:
    raw = load_config().raw
    bad = dict(raw, tau_n_s=-1)
    with pytest.raises(SynthesisConfigError, match="tau_n_s"):
        parse_config(bad)
    bad = {**raw, "lambda_search": {**raw["lambda_search"], "lambda2_s": [0.0, 5.0]}}
    with pytest.raises(SynthesisConfigError, match="lambda_search.lambda2_s"):
        parse_config(bad)
    with pytest.raises(SynthesisConfigError, match="mu_s"):
        parse_config(dict(raw, mu_s=40.0))


def test_config_errors_are_one_line_with_the_value() -> None:
    raw = load_config().raw
    with pytest.raises(SynthesisConfigError) as exc:
        parse_config(dict(raw, tau_n_s=-1))
    assert str(exc.value) == "tau_n_s: Input should be greater than 0, got -1"
    with pytest.raises(SynthesisConfigError, match=r"^mu_s: must be <= 35, got 40\.0$"):
        parse_config(dict(raw, mu_s=40.0))
    bad = {**raw, "lambda_search": {**raw["lambda_search"], "lambda3": [0.5, -0.5]}}
    with pytest.raises(SynthesisConfigError) as exc:
        parse_config(bad)
    assert "\n" not in str(exc.value) and str(exc.value).count("got [0.5, -0.5]") == 1
    assert issubclass(SynthesisConfigError, MapTestbedConfigError)


def test_unreadable_or_invalid_config_file_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(SynthesisConfigError, match="cannot be read"):
        load_config(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("box: [unclosed\n", encoding="utf-8")
    with pytest.raises(SynthesisConfigError, match="invalid YAML"):
        load_config(broken)
    broken.write_text("- a list\n", encoding="utf-8")
    with pytest.raises(SynthesisConfigError, match="<root>: expected a mapping"):
        load_config(broken)

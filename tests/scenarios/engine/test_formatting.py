"""The reports' number formats, Markdown tables and JSON values, against written-out strings."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from scenarios.engine.formatting import fixed, interval, jsonable, md_table, percent, sig


@pytest.mark.parametrize(("x", "digits", "text"), [
    (4443.572468598923, 4, "4444"), (0.9033333333333333, 3, "0.903"), (-0.55, 4, "-0.55"),
    (12345.678, 4, "1.235e+04"), (0.00012345, 2, "0.00012"), (0.0, 4, "0"), (2.5, 1, "2"),
    (np.float64(33.08), 4, "33.08"), (np.float32(0.5), 3, "0.5"),
    (36000, 4, "36000"), (np.int64(7), 2, "7"),  # a count is never rounded
])
def test_sig_writes_significant_digits(x: object, digits: int, text: str) -> None:
    assert sig(x, digits) == text


@pytest.mark.parametrize("x", [None, math.nan, math.inf, -math.inf, np.float64("nan")])
def test_a_missing_or_non_finite_number_is_the_missing_text(x: object) -> None:
    assert sig(x) == "n/r" and sig(x, missing="not reached") == "not reached"
    assert fixed(x) == "-" and fixed(x, 2, missing="n/a") == "n/a"  # type: ignore[arg-type]
    assert percent(x, missing="n/a") == "n/a"  # type: ignore[arg-type]


def test_text_stays_text_and_a_number_in_text_is_a_number() -> None:
    assert sig("certified") == "certified" and sig("") == ""
    assert sig("inf", missing="inf (not certified)") == "inf (not certified)"  # a design file's gamma
    assert sig("176.23") == "176.2"


def test_fixed_percent_interval() -> None:
    assert fixed(2.675, 2) == "2.67"  # the binary double just below 2.675
    assert fixed(3599.5, 0) == "3600" and fixed(7, 1) == "7.0"
    assert percent(0.95) == "95%" and percent(0.12345, 1) == "12.3%"
    assert interval((0.2, 0.8)) == "[0.2, 0.8]"
    assert interval([100.0, 400.0], 6) == "[100, 400]"
    assert interval((math.nan, 70.0), missing="inf") == "[inf, 70]"


def test_md_table() -> None:
    assert md_table(("a", "b"), [("1", 2), (3.5, "x")]) == [
        "| a | b |", "|---|---|", "| 1 | 2 |", "| 3.5 | x |"]
    assert md_table(["only"]) == ["| only |", "|---|"]


def test_jsonable_gives_strict_json() -> None:
    doc = {"a": math.nan, "b": [1.5, math.inf, {"c": -math.inf, "d": 2}], "e": (np.float64(0.25),
           np.float64("nan")), "f": np.int64(3), "g": np.bool_(True), 4: "key", "h": None}
    text = json.dumps(jsonable(doc), allow_nan=False, sort_keys=True)
    assert json.loads(text) == {"a": None, "b": [1.5, None, {"c": None, "d": 2}],
                                "e": [0.25, None], "f": 3, "g": True, "4": "key", "h": None}
    assert type(jsonable(np.float64(0.1))) is float and jsonable(0.1) == 0.1

"""Gain-grid file format and interpolation, against scipy's RegularGridInterpolator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import RegularGridInterpolator

from lpv_controller_node.gain_grid import GainGrid, load_gain_grid, save_gain_grid
from map_interfaces.errors import GainGridError


def random_grid(rng: np.random.Generator, shape: tuple[int, int, int]) -> GainGrid:
    axes = [np.sort(rng.uniform(lo, hi, n)) if n > 1 else np.array([0.5 * (lo + hi)])
            for (lo, hi), n in zip([(0.2, 0.8), (100, 400), (0, 70)], shape, strict=True)]
    return GainGrid(axes[0], axes[1], axes[2], rng.normal(size=(*shape, 3)))


def test_interpolation_matches_scipy_inside_the_box() -> None:
    rng = np.random.default_rng(0)
    grid = random_grid(rng, (4, 3, 5))
    interp = RegularGridInterpolator(grid.axes, grid.gains, method="linear")
    for _ in range(200):
        q = [rng.uniform(a[0], a[-1]) for a in grid.axes]
        got = grid.lookup(*q)
        assert not got.clamped
        np.testing.assert_allclose(got.gain, interp(q)[0], rtol=0, atol=1e-12)


def test_exact_at_nodes_and_length_one_axis() -> None:
    rng = np.random.default_rng(1)
    grid = random_grid(rng, (3, 2, 1))
    for i, K in enumerate(grid.axes[0]):
        for j, T in enumerate(grid.axes[1]):
            got = grid.lookup(K, T, 12.3)  # tau off the single node: clamped, same gain
            np.testing.assert_allclose(got.gain, grid.gains[i, j, 0], atol=1e-14)
            assert got.clamped


def test_outside_box_is_clamped_and_flagged() -> None:
    grid = random_grid(np.random.default_rng(2), (3, 3, 3))
    got = grid.lookup(1.0, 50.0, 100.0)
    assert got.clamped
    assert got.rho_used == (grid.axes[0][-1], grid.axes[1][0], grid.axes[2][-1])
    np.testing.assert_allclose(got.gain, grid.gains[-1, 0, -1])


def test_nan_scheduling_selects_conservative_corner() -> None:
    grid = random_grid(np.random.default_rng(3), (3, 3, 3))
    got = grid.lookup(math.nan, math.nan, math.inf)
    assert got.clamped
    np.testing.assert_allclose(got.gain, grid.gains[-1, 0, -1])


def test_round_trip(tmp_path: Path) -> None:
    grid = random_grid(np.random.default_rng(4), (2, 3, 2))
    path = tmp_path / "g.json"
    save_gain_grid(grid, path)
    back = load_gain_grid(path)
    np.testing.assert_array_equal(back.gains, grid.gains)
    for a, b in zip(back.axes, grid.axes, strict=True):
        np.testing.assert_array_equal(a, b)


def _doc(tmp_path: Path) -> dict[str, object]:
    grid = random_grid(np.random.default_rng(5), (2, 2, 2))
    return grid.to_dict()


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.pop("gains"), "gains"),
        (lambda d: d.update(schema_version=99), "schema_version"),
        (lambda d: d.update(gains=[[1.0, 2.0]]), "gains"),
        (lambda d: d["axes"].update(T_s=[400.0, 100.0]), "axes.T_s"),
        (lambda d: d["axes"].pop("tau_s"), "axes.tau_s"),
        (lambda d: d["actuator_filter"].update(Lambda_per_s=-1), "actuator_filter.Lambda_per_s"),
        (lambda d: d.update(state_order=["u", "x", "x_e"]), "state_order"),
        (lambda d: d.update(certificate="proven"), "certificate"),
        (lambda d: d.update(kind="other"), "kind"),
    ],
)
def test_bad_files_name_the_field(tmp_path: Path, mutate, field: str) -> None:  # type: ignore[no-untyped-def]
    doc = _doc(tmp_path)
    mutate(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(GainGridError) as err:
        load_gain_grid(path)
    assert str(err.value).startswith(field), str(err.value)


def test_non_finite_gain_rejected(tmp_path: Path) -> None:
    doc = _doc(tmp_path)
    text = json.dumps(doc).replace(str(doc["gains"][0][0][0][0]), "NaN", 1)  # type: ignore[index]
    path = tmp_path / "nan.json"
    path.write_text(text)
    with pytest.raises(GainGridError, match="gains"):
        load_gain_grid(path)


def test_unreadable_and_invalid_json(tmp_path: Path) -> None:
    with pytest.raises(GainGridError, match="cannot be read"):
        load_gain_grid(tmp_path / "missing.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(GainGridError, match="not valid JSON"):
        load_gain_grid(tmp_path / "x.json")


json_values = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children,
                                                                       max_size=4),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(doc=json_values, key=st.sampled_from(["gains", "axes", "actuator_filter", "schema_version",
                                            "state_order", "design", "certificate", "kind"]))
def test_loader_never_raises_anything_but_gain_grid_error(doc: object, key: str) -> None:
    base = random_grid(np.random.default_rng(6), (2, 2, 2)).to_dict()
    base[key] = doc
    for candidate in (doc, base):
        try:
            GainGrid.from_dict(candidate)
        except GainGridError:
            pass

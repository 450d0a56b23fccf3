"""The lpv-2dof law against closed-form references (exact ZOH inverse, anti-windup, bumpless
band switch) and its parameter checks."""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from lpv_controller_node.law import ControllerConfig, LawInput, PumpLimits
from lpv_controller_node.registry import BUILTIN, resolve
from lpv_controller_node.two_dof import LPV2DOF
from lpv_controller_node.two_dof_design import (
    DEFAULT_TWO_DOF_DESIGN_PATH,
    FILE_KIND,
    SCHEMA_VERSION,
    ReferencePath,
    load_two_dof_design,
    save_two_dof_design,
)
from map_interfaces.errors import ControllerConfigError, GainGridError


def write_design(path: Path, bands: list[tuple[float, float, float, float]], *,
                 slew: float | None = 2.0, hysteresis_s: float = 4.9,
                 **reference: Any) -> Path:
    ref = {"model_time_constant_s": 40.0, "ff_headroom": 1.0, "ref_delay_factor": 1.0,
           "feedforward": True, "model_order": 1, "delay_sd_factor": 2.0, **reference}
    doc = {"schema_version": SCHEMA_VERSION, "kind": FILE_KIND, "certified_loop": "none",
           "bands": [{"tau_hat_lo_s": a, "tau_hat_hi_s": b, "kn_x_per_s": kx, "kn_e_per_s2": ke}
                     for a, b, kx, ke in bands],
           "reference": ref,
           "scheduling": {"K_range_mmhg_h_per_ml": [0.043, 1.0], "T_range_s": [100.0, 400.0],
                          "tau_range_s": [0.0, 70.0], "hysteresis_s": hysteresis_s},
           "pump_slew_ml_per_h_per_s": slew}
    path.write_text(json.dumps(doc))
    return path


def law_input(t: float, map_mmhg: float, ref: float, K: float, T: float, tau: float,
              prev: float, limits: PumpLimits | None = None) -> LawInput:
    return LawInput(t, map_mmhg, ref, K, T, tau, prev, limits or PumpLimits(), 1.0, 70.0)


def test_registered_as_builtin() -> None:
    assert BUILTIN["lpv-2dof"] == "lpv_controller_node.two_dof:LPV2DOF"
    assert resolve("lpv-2dof")[0] is LPV2DOF


@pytest.mark.parametrize(("slew", "order"), [(None, 1), (2.0, 1), (2.0, 2)])
def test_feedforward_makes_the_delay_free_plant_follow_the_reference_model(
        tmp_path: Path, slew: float | None, order: int) -> None:
    """Nominal delay-free plant (22) stepped exactly (ZOH): x_{k+1} = a x_k + K (1 - a) u_k.
    With the exact ZOH inverse the plant equals the reference model at every sample, so the
    feedback (here non-zero gains) never acts and x_e stays 0; the governor keeps the request
    deliverable (limits and slew) and r_m never passes r."""
    K, T = 0.5, 250.0
    law = LPV2DOF(ControllerConfig(), str(write_design(
        tmp_path / "d.json", [(0.0, 70.0, -0.05, 1e-3)], slew=slew, model_order=order)))
    a = math.exp(-1.0 / T)
    x, u = 0.0, 0.0
    for k in range(900):
        r = 70.0 if k < 10 else 80.0
        if k > 0:
            assert abs(x - law.r_m_mmhg) < 1e-9
            assert law.r_m_mmhg <= 10.0 + 1e-9
        out = law.step(law_input(float(k), 70.0 + x, r, K, T, 0.0, u))
        assert abs(law.x_e_mmhg_s) < 1e-9
        assert 0.0 <= out.rate_ml_per_h <= 120.0
        if slew is not None:
            assert abs(out.rate_ml_per_h - u) <= slew + 1e-9
        u = out.rate_ml_per_h
        x = a * x + K * (1.0 - a) * u
    assert x == pytest.approx(10.0, abs=0.05)


def test_without_feedforward_the_reference_model_still_follows_its_own_slew_limited_input(
        tmp_path: Path) -> None:
    """feedforward=False removes v_ff from the command only: the reference model keeps moving as
    the nominal response to its own (slew-limited) input, so it reaches r as with feedforward."""
    path = str(write_design(tmp_path / "d.json", [(0.0, 70.0, -0.05, 1e-3)], slew=2.0))
    with_ff, without = LPV2DOF(ControllerConfig(), path), LPV2DOF(ControllerConfig(), path,
                                                                  feedforward=False)
    for k in range(900):
        r = 70.0 if k < 10 else 80.0
        for law in (with_ff, without):
            law.step(law_input(float(k), 70.0, r, 0.5, 250.0, 0.0, 0.0))
        assert without.r_m_mmhg == with_ff.r_m_mmhg
    assert without.r_m_mmhg == pytest.approx(10.0, abs=0.05)


@pytest.mark.parametrize(("tau_s", "tau_sd_s", "delay_s"), [
    (10.0, 0.0, 10.0),    # exact scheduling (the oracle): tau_hat
    (10.0, 5.0, 20.0),    # tau_hat + 2 sd
    (65.0, 10.0, 70.0)])  # at most tau_max
def test_the_integrator_compares_with_the_model_at_the_cautious_delay(
        tmp_path: Path, tau_s: float, tau_sd_s: float, delay_s: float) -> None:
    """y_m = r_m(t - c_ref tau_c), tau_c = min(tau_hat + c_sd sd, tau_max); c_ref = 1, c_sd = 2."""
    law = LPV2DOF(ControllerConfig(), str(write_design(
        tmp_path / "d.json", [(0.0, 70.0, -0.05, 1e-3)], delay_sd_factor=2.0)))
    model: dict[float, float] = {}
    u = 0.0
    for k in range(200):
        r = 70.0 if k < 5 else 80.0
        inp = replace(law_input(float(k), 70.0, r, 0.5, 250.0, tau_s, u), tau_sd_s=tau_sd_s)
        u = law.step(inp).rate_ml_per_h
        model[float(k)] = law._model_mmhg[-1]  # r_m at t_k, as the law stored it
        if k >= 80:
            assert law.last_y_m_mmhg == model[k - delay_s]
    assert model[199.0] > 9.0  # the model did move: the comparison is not trivially 0 = 0


def test_anti_windup_freezes_the_integrator_at_the_pump_limit(tmp_path: Path) -> None:
    """MAP held 20 mmHg below target: the request saturates at u_max and conditional integration
    stops x_e; without anti-windup x_e grows by h * error every step."""
    path = str(write_design(tmp_path / "d.json", [(0.0, 70.0, -0.05, 1e-3)], slew=None))
    runs = {}
    for aw in (True, False):
        law = LPV2DOF(ControllerConfig(anti_windup=aw), path, feedforward=False)
        prev = 0.0
        for k in range(300):
            out = law.step(law_input(float(k), 70.0, 90.0, 0.5, 250.0, 0.0, prev))
            prev = out.rate_ml_per_h
        runs[aw] = (law.x_e_mmhg_s, prev)
    x_e_aw, rate_aw = runs[True]
    x_e_free, _ = runs[False]
    assert rate_aw == 120.0
    # reference model y_m reaches 20 mmHg: without anti-windup x_e ~ sum of the errors
    assert x_e_free > 20.0 * 250.0
    assert x_e_aw < 0.2 * x_e_free
    # frozen: the integral action alone just saturates the pump (T/K kn_e x_e ~ u_max)
    assert (250.0 / 0.5) * 1e-3 * x_e_aw < 2.0 * 120.0


def test_band_switch_is_bumpless_and_has_hysteresis(tmp_path: Path) -> None:
    """Across a band change only the proportional gain jumps: x_e is rescaled so that the
    integral action kn_e x_e is continuous."""
    path = str(write_design(tmp_path / "d.json",
                            [(0.0, 10.0, -0.05, 1e-3), (10.0, 70.0, -0.02, 1e-4)], slew=None))
    law = LPV2DOF(ControllerConfig(), path, feedforward=False)
    K, T, y, r = 0.5, 250.0, 79.0, 80.0
    prev = 0.0
    for k in range(50):  # integrator charged at MAP 79 vs target 80 in band 0, unsaturated
        prev = law.step(law_input(float(k), y, r, K, T, 9.0, prev)).rate_ml_per_h
    assert 0.0 < prev < 120.0 and law.band_index == 0
    x_e = law.x_e_mmhg_s
    e_y = (y - 70.0) - law.last_y_m_mmhg          # y - y_m (the model has settled at r)
    out = law.step(law_input(50.0, y, r, K, T, 10.0, prev))
    assert law.band_index == 1
    assert 1e-4 * out.x_e_mmhg_s == pytest.approx(1e-3 * x_e, rel=1e-12)
    before = (T / K) * (-0.05 * e_y + 1e-3 * x_e)
    assert out.u_a_ml_per_h - before == pytest.approx((T / K) * (0.05 - 0.02) * e_y, abs=1e-9)
    assert law.band_of(5.2) == 1          # 10 - 4.9 = 5.1: still band 1
    assert law.band_of(5.0) == 0


def test_resync_continues_the_rate(tmp_path: Path) -> None:
    path = str(write_design(tmp_path / "d.json", [(0.0, 70.0, -0.05, 1e-3)], slew=None))
    law = LPV2DOF(ControllerConfig(), path, feedforward=False)
    inp = law_input(0.0, 78.0, 78.0, 0.5, 250.0, 0.0, 30.0)
    law.resync(30.0, inp)
    out = law.step(law_input(1.0, 78.0, 78.0, 0.5, 250.0, 0.0, 30.0))
    assert out.rate_ml_per_h == pytest.approx(30.0, abs=1e-9)


@pytest.mark.parametrize(("params", "field"), [
    ({"model_time_constant_s": -1.0}, "model_time_constant_s"),
    ({"ff_headroom": 2.0}, "ff_headroom"),
    ({"model_order": 3}, "model_order"),
    ({"ref_delay_factor": math.nan}, "ref_delay_factor"),
    ({"delay_sd_factor": -1.0}, "delay_sd_factor"),
    ({"feedforward": "yes"}, "feedforward"),
    ({"design_path": "/no/such/file.json"}, "design_path"),
])
def test_bad_parameters_raise_naming_the_field(params: dict[str, Any], field: str) -> None:
    with pytest.raises(ControllerConfigError, match=field):
        LPV2DOF(ControllerConfig(), **params)


def test_bad_design_file_raises_naming_the_key(tmp_path: Path) -> None:
    p = write_design(tmp_path / "d.json", [(0.0, 70.0, 0.05, 1e-3)])  # kn_x must be <= 0
    with pytest.raises(ControllerConfigError, match=r"bands\[0\].kn_x_per_s"):
        load_two_dof_design(p)
    p.write_text(json.dumps({"kind": "other"}))
    with pytest.raises(GainGridError, match="kind"):
        load_two_dof_design(p)


def test_a_reference_field_missing_from_the_file_is_named_in_a_warning(tmp_path: Path) -> None:
    p = write_design(tmp_path / "d.json", [(0.0, 70.0, -0.05, 1e-3)])
    doc = json.loads(p.read_text())
    del doc["reference"]["delay_sd_factor"]
    p.write_text(json.dumps(doc))
    with pytest.warns(FutureWarning, match=r"reference.delay_sd_factor: missing .* 2.0"):
        d = load_two_dof_design(p)
    assert d.reference.delay_sd_factor == 2.0


def test_shipped_design_states_every_reference_field() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        d = load_two_dof_design()
    raw = json.loads(DEFAULT_TWO_DOF_DESIGN_PATH.read_text(encoding="utf-8"))["reference"]
    assert set(raw) == {f.name for f in dataclasses.fields(ReferencePath)}
    assert d.reference == ReferencePath(**raw)


def test_design_slew_limit_is_applied_by_the_law(tmp_path: Path) -> None:
    law = LPV2DOF(ControllerConfig(), str(write_design(tmp_path / "d.json",
                                                       [(0.0, 70.0, -0.05, 1e-3)], slew=2.0)))
    out = law.step(law_input(0.0, 60.0, 80.0, 0.5, 250.0, 0.0, 10.0))
    assert out.rate_ml_per_h == pytest.approx(12.0)
    assert law.limits.max_slew_ml_per_h_per_s == 2.0


def test_shipped_design_round_trips(tmp_path: Path) -> None:
    d = load_two_dof_design()
    save_two_dof_design(d, tmp_path / "copy.json")
    again = load_two_dof_design(tmp_path / "copy.json")
    assert again.bands == d.bands and again.reference == d.reference
    assert again.scheduling == d.scheduling and again.extra == d.extra
    assert json.loads((tmp_path / "copy.json").read_text())["certified_loop"] == "sampled-1s-zoh"

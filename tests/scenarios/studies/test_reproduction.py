"""Paper reproduction: claims evaluated from numbers, Table II comparison, the generated document."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from lpv_controller_node.gain_grid import GainGrid
from map_interfaces.paper import TABLE_II
from scenarios.studies.reproduction import (
    CLAIMS,
    ClaimSpec,
    design_claims,
    evaluate_claim,
    reproduce,
)


def test_claims_are_evaluated_from_the_numbers() -> None:
    faster = ClaimSpec("s", "Fig. 3", "LPV settles faster", "settle_s", "lpv", "<", "pi")
    assert evaluate_claim(faster, {"lpv": {"settle_s": 310.0}, "pi": {"settle_s": 420.0}}).holds is True
    res = evaluate_claim(faster, {"lpv": {"settle_s": 500.0}, "pi": {"settle_s": 420.0}})
    assert res.holds is False and res.text == "LPV 500 < PI 420 -> does not hold"
    # Not reached is the worst value: LPV settles, PI never does -> holds; both never -> undecided.
    assert evaluate_claim(faster, {"lpv": {"settle_s": 310.0}, "pi": {"settle_s": math.nan}}).holds
    assert evaluate_claim(faster, {"lpv": {"settle_s": math.nan}, "pi": {"settle_s": 1.0}}).holds is False
    assert evaluate_claim(faster, {"lpv": {"settle_s": math.nan}, "pi": {"settle_s": math.nan}}).holds is None
    band = ClaimSpec("s", "Fig. 5", "more in band", "band", "lpv", ">", "pi", higher_is_better=True)
    assert evaluate_claim(band, {"lpv": {"band": math.nan}, "pi": {"band": 0.1}}).holds is False
    sse = ClaimSpec("s", "Fig. 3", "zero SSE", "sse", "lpv", "<=", 0.5)
    assert evaluate_claim(sse, {"lpv": {"sse": 0.4}, "pi": {}}).holds is True
    assert evaluate_claim(sse, {"lpv": {"sse": 0.6}, "pi": {}}).holds is False


def test_every_claim_names_a_paper_scenario_and_a_figure() -> None:
    assert {c.scenario for c in CLAIMS} == {"paper_tracking", "paper_disturbance_noise",
                                            "paper_delay_underestimate"}
    assert all(re.fullmatch(r"Fig\. [356]", c.figure) for c in CLAIMS)


def test_design_rows_compare_gamma_with_table_ii(test_grid: GainGrid) -> None:
    rows = {q: (ours, verdict) for q, _, ours, verdict in design_claims(test_grid)}
    assert "absent" in rows["gamma"][0] and rows["gamma"][1] == "not evaluated"
    designed = GainGrid(test_grid.K_axis_mmhg_h_per_ml, test_grid.T_axis_s, test_grid.tau_axis_s,
                        test_grid.gains, design={"gamma": 120.0, "gamma_units": "mmHg s per mmHg",
                                                 "lambda2": 10.45, "lambda3": -0.2})
    rows = {q: (ours, verdict) for q, _, ours, verdict in design_claims(designed)}
    assert "120" in rows["gamma"][0] and "mmHg s per mmHg" in rows["gamma"][0]
    assert "does not hold" in rows["gamma"][1]
    assert f"ratio {120.0 / TABLE_II['gamma']:.3g}" in rows["gamma"][1]
    assert rows["lambda2"][1] == "same as Table II" and rows["lambda3"][1] == "differs from Table II"


@pytest.mark.slow
def test_reproduce_writes_the_document_and_its_figures(tmp_path: Path, test_grid_path: Path) -> None:
    result = reproduce(tmp_path / "docs", gain_grid_path=test_grid_path, duration_s=900.0,
                       cohort_patients=0, progress=False)
    md = result.markdown_path.read_text()
    for name in ("paper_tracking", "paper_disturbance_noise", "paper_delay_underestimate"):
        assert f"## {name}" in md
    links = re.findall(r"\]\((figures/[^)]+\.png)\)", md)
    assert len(links) == len(result.figures) == 7  # 3 x (MAP/infusion, scheduling) + 1 disturbance
    for link in links:
        assert (tmp_path / "docs" / link).stat().st_size > 10_000, link
    assert "Shortened runs" in md and "certificate: none" in md.replace("`", "")
    assert "absent from the grid's `design` dict" in md
    assert len(result.claims) == len(CLAIMS)
    # Every verdict in the document is the one the measured numbers give.
    for c in result.claims:
        verdict = {True: "holds", False: "does not hold", None: "not evaluable"}[c.holds]
        assert c.text.endswith(verdict)
        assert f"| {c.spec.scenario} | {c.spec.claim} | {c.text.rsplit(' -> ', 1)[0]} | {verdict} |" in md
    held = sum(1 for c in result.claims if c.holds)
    assert f"{held} of {len(CLAIMS)} of the paper's claims hold" in md


@pytest.mark.slow
def test_reproduce_cli_with_a_cohort(tmp_path: Path, test_grid_path: Path) -> None:
    import argparse

    from scenarios.studies.commands import add_subcommands

    parser = argparse.ArgumentParser(prog="map-testbed")
    add_subcommands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["reproduce", "--out", str(tmp_path / "docs"), "--gain-grid",
                              str(test_grid_path), "--duration-s", "600", "--cohort-patients", "2",
                              "--cohort-dir", str(tmp_path / "cache"), "--workers", "2", "--quiet"])
    assert args.func(args) == 0
    md = (tmp_path / "docs" / "reproduction.md").read_text()
    assert "## Cohort study" in md and "Wilson" in md
    for link in re.findall(r"\]\((figures/cohort_[^)]+\.png)\)", md):
        assert (tmp_path / "docs" / link).exists(), link
    assert (tmp_path / "cache" / "per_patient.parquet").exists()

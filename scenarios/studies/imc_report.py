"""The ``lpv-imc`` part of docs/synthesis.md (called by ``map-testbed synthesis-report``).

The derivation comes from ``docs/synthesis_lpv_imc.md`` (included verbatim); the generated part
reads the shipped design file: its certificate, the delay-rate bound it rests on, and the
verification records of ``map-testbed synthesize-imc``.
"""

from __future__ import annotations

from pathlib import Path

from lpv_controller_node.imc_design import DEFAULT_IMC_DESIGN_PATH, load_imc_design
from scenarios.engine.formatting import interval, md_table, sig

STATIC_PART = "synthesis_lpv_imc.md"


def imc_sections(docs: Path) -> list[str]:
    """The static derivation and the shipped design's certificate and checks."""
    d = load_imc_design()
    lines = (docs / STATIC_PART).read_text(encoding="utf-8").rstrip().splitlines()
    rows = []
    for r in d.verification:
        ratio = r["stable_delay_ratio_at_T_min"]
        rows.append([sig(r["tau_hat_s"], 3), interval(r["delay_range_s"], 3), sig(r["mu_s"], 3),
                     sig(r["disturbance_filter_s"], 4), sig(r["loop_gain"], 4),
                     sig(r["sampled_radius_max"], 5), sig(r["K_told_0.7"], 5),
                     sig(r["K_told_1.4"], 5), "stable to 8 x" if ratio is None else sig(ratio, 3)])
    return [*lines, "", "### Shipped design (generated)", "",
            f"File `lpv_controller_node/data/{DEFAULT_IMC_DESIGN_PATH.name}`: certified for a true "
            f"delay up to **{sig(d.delay_ratio_max, 3)} x** the estimate; |dtau/dt| <= "
            f"{sig(d.delay_rate_bound, 3)} under the law's slew limit of "
            f"{sig(d.pump_slew_ml_per_h_per_s, 3)} ml/h per s "
            f"(`{d.provenance.get('delay_rate_bound_source', '?')}`); small-gain margin kappa = "
            f"{sig(d.small_gain_margin, 3)}; T_r = {sig(d.reference_time_constant_s, 3)} s, "
            f"T_d,min = {sig(d.disturbance_filter_min_s, 3)} s, c_sd = "
            f"{sig(d.delay_sd_factor, 3)}.", "",
            *md_table(["tau_hat [s]", "admitted delays [s]", "mu [s]", "T_d [s]",
                       "loop gain (sweep; <= 1/kappa)", "sampled radius, K exact",
                       "K told x 0.7", "K told x 1.4", "frozen loop stable up to (true / told)"], rows), ""]

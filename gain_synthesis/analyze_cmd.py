"""`analyze` command: certify gamma for a given gain-grid file (default: the shipped grid).

The closed loop with the file's gains is substituted into Theorem 1; the LMI is solved in the
congruence-transformed form (19) with Y := K U (slack structure V2 = lambda2 V, V3 = lambda3 V),
which is linear in the remaining variables and uses the same scaling as the synthesis. (The
direct form (9) with free V1, V2, V3 was tried and removed: Clarabel does not converge on it under
these data, see the report's section "Theorem 1 in form (9)".) A grid holding one constant gain
(``design.variant: polytopic``) is certified on the whole box by the polytopic form instead.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from gain_synthesis.config import load_config, parse_config
from gain_synthesis.gridded import Variant
from gain_synthesis.gridded_design import certify_shipped
from gain_synthesis.paramdep import DesignGrid
from lpv_controller_node.gain_grid import load_gain_grid
from map_interfaces.errors import GainGridError, check_choice

DEFAULT_LAMBDAS = ((35.0, 0.0), (113.7, 0.3), (350.0, 0.0))


def analyze_grid_file(gains: str | Path | None, config: str | Path | None = None,
                      fine: bool = True) -> dict[str, Any]:
    """Certificate (gamma, outcome) of a gain grid at its nodes and on a fine grid."""
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")
    grid = load_gain_grid(gains)
    if config is not None:
        cfg = load_config(config)
    elif "config" in grid.provenance:
        cfg = parse_config(grid.provenance["config"])
    else:
        cfg = load_config(None)
    if not fine:
        cfg = cfg.with_overrides(**{"verification.fine_grid_points": 2})
    lams = []
    if "lambda2_s" in grid.design and "lambda3" in grid.design:
        lams.append((float(grid.design["lambda2_s"]), float(grid.design["lambda3"])))
    lams += [lam for lam in DEFAULT_LAMBDAS if lam not in lams]
    if grid.design.get("variant") == "polytopic":
        from gain_synthesis.polytopic_design import analyze_whole_box

        out = analyze_whole_box(cfg, grid, lams)
        out.update(gains_file=str(gains) if gains is not None else "shipped default",
                   variant="polytopic", xe_time_unit_s=cfg.model.xe_time_unit_s,
                   file_gamma=grid.design.get("gamma"))
        return out
    variant = Variant(check_choice("design.variant", grid.design.get("variant", cfg.model.variant),
                                   tuple(v.value for v in Variant), error=GainGridError))
    setup = cfg.setup(variant)
    tau0 = setup.grid.axes[2][0]
    K_ax = tuple(float(v) for v in grid.K_axis_mmhg_h_per_ml)
    T_ax = tuple(float(v) for v in grid.T_axis_s)
    dg = DesignGrid(box=(grid.box[0], grid.box[1], cfg.box[2]), axes=(K_ax, T_ax, (tau0,)))
    from dataclasses import replace

    setup = replace(setup, grid=dg)
    gains_at: dict[tuple[float, ...], np.ndarray] = {}
    for K in K_ax:
        for T in T_ax:
            g = [grid.lookup(K, T, tau).gain for tau in grid.tau_axis_s]
            if max(float(np.max(np.abs(gi - g[0]))) for gi in g) > 1e-12:
                raise GainGridError("gains: tau-dependent gains are not supported by analyze")
            gains_at[(K, T, tau0)] = g[0].reshape(1, 3)
    best: dict[str, Any] = {}
    for lam2, lam3 in lams:
        res = certify_shipped(cfg, setup, gains_at, lam2, lam3)
        g = res.get("design_points", {}).get("gamma", math.inf)
        if res.get("design_points", {}).get("outcome") == "certified":
            if not best or float(g) < float(best["design_points"]["gamma"]):
                best = res
            break
        if not best:
            best = res
    best["gains_file"] = str(gains) if gains is not None else "shipped default"
    best["variant"] = variant.value
    best["xe_time_unit_s"] = cfg.model.xe_time_unit_s
    best["file_gamma"] = grid.design.get("gamma")
    return best

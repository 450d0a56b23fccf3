"""CLI: ``synthesize``, ``synthesize-2dof`` and ``analyze`` subcommands.

The project CLI (``map-testbed``) calls :func:`add_subcommands`; ``python -m gain_synthesis`` works
stand-alone. The report ``map-testbed synthesis-report`` simulates closed loops, so it lives with
the studies (:mod:`scenarios.studies.synthesis_report`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from gain_synthesis.config import DEFAULT_CONFIG_PATH, load_config
from lpv_controller_node.imc_design import DEFAULT_IMC_DESIGN_PATH
from lpv_controller_node.two_dof_design import DEFAULT_TWO_DOF_DESIGN_PATH
from map_interfaces.errors import MapTestbedConfigError


def _synthesize(args: argparse.Namespace) -> int:
    from gain_synthesis.gridded_design import SynthesisStatus, run_synthesis
    from lpv_controller_node.gain_grid import save_gain_grid

    cfg = load_config(args.config)
    if args.quick:
        tau_lo, tau_hi = cfg.box[2]  # delays checked: the ends and the middle of the tau box
        cfg = cfg.with_overrides(**{"grid_points.K": 3, "grid_points.T": 3,
                                    "lambda_search.coarse_points": [4, 3],
                                    "lambda_search.refine_iterations": 2,
                                    "verification.delays_s": [tau_lo, 0.5 * (tau_lo + tau_hi),
                                                              tau_hi]})
    if args.variant:
        cfg = cfg.with_overrides(variant=args.variant)
    if args.form == "polytopic":
        from gain_synthesis.polytopic_design import run_whole_box

        wb = run_whole_box(cfg, command=" ".join(sys.argv))
        digest = save_gain_grid(wb.grid, args.out)
        d = wb.grid.design
        print(f"wrote {args.out} (sha256 {digest[:12]}), polytopic whole-box design, gamma "
              f"{d['gamma']:.4g} (x_e unit {d['xe_time_unit_s']} s), certificate "
              f"{wb.grid.certificate}, status {wb.grid.verification['status']}, "
              f"{wb.elapsed_s:.1f} s")
        return 0 if wb.ok else 1
    run = run_synthesis(cfg, workers=args.workers, show_progress=not args.no_progress,
                        command=" ".join(sys.argv))
    digest = save_gain_grid(run.grid, args.out)
    d = run.grid.design
    print(f"wrote {args.out} (sha256 {digest[:12]}), variant {d['variant']}, gamma "
          f"{d['gamma']:.4g} (x_e unit {d['xe_time_unit_s']} s), certificate "
          f"{run.grid.certificate}, status {run.status.value}, {run.elapsed_s:.1f} s")
    return 0 if run.status is SynthesisStatus.CERTIFIED else 1


def _synthesize_2dof(args: argparse.Namespace) -> int:
    from gain_synthesis.two_dof_synthesis import run_two_dof_synthesis
    from lpv_controller_node.two_dof_design import TwoDofDesign, save_two_dof_design

    run = run_two_dof_synthesis(margins=not args.no_margins,
                                log=None if args.no_progress else print)
    design = TwoDofDesign.from_dict(run.document)  # validates what the law will read
    save_two_dof_design(design, args.out)
    print(f"wrote {args.out}: {len(design.bands)} bands, certified loop "
          f"{design.certified_loop}, checks {'passed' if run.ok else 'FAILED'}, "
          f"synthesis wall time {run.elapsed_s:.1f} s")
    return 0 if run.ok else 1


def _synthesize_imc(args: argparse.Namespace) -> int:
    from gain_synthesis.imc_synthesis import run_imc_synthesis
    from lpv_controller_node.imc_design import ImcDesign, save_imc_design

    design, ok, elapsed = run_imc_synthesis()
    ImcDesign.from_dict(design.to_dict())  # validates what the law will read
    save_imc_design(design, args.out)
    worst = max(r["sampled_radius_max"] for r in design.verification)
    print(f"wrote {args.out}: certified for a true delay up to {design.delay_ratio_max:g} x the "
          f"estimate, |dtau/dt| <= {design.delay_rate_bound:.3f} under the "
          f"{design.pump_slew_ml_per_h_per_s:g} ml/h per s slew limit, frozen sampled radius "
          f"<= {worst:.4f}, checks {'passed' if ok else 'FAILED'}, {elapsed:.1f} s")
    return 0 if ok else 1


def _analyze(args: argparse.Namespace) -> int:
    from gain_synthesis.analyze_cmd import analyze_grid_file

    res = analyze_grid_file(args.gains, args.config, fine=not args.no_fine)
    print(json.dumps(res, indent=1, default=str))
    cert = res.get("design_points") or res.get("whole_box") or {}  # gridded | polytopic file
    ok = cert.get("outcome") == "certified"
    return 0 if ok and math.isfinite(float(cert["gamma"])) else 1


def add_subcommands(subparsers: Any) -> None:
    """Add ``synthesize`` and ``analyze`` to an argparse subparsers object."""
    p = subparsers.add_parser("synthesize", help="Theorem 2 gain synthesis -> gain-grid file")
    p.add_argument("--config", default=str(DEFAULT_CONFIG_PATH), help="synthesis YAML config")
    p.add_argument("--out", required=True, help="output gain-grid JSON")
    p.add_argument("--workers", type=int, default=None, help="processes for the lambda search")
    p.add_argument("--quick", action="store_true", help="coarse 3x3 grid, small lambda search")
    p.add_argument("--variant", choices=["paper", "rigorous"], default=None,
                   help="variant written to the file (default: from the config)")
    p.add_argument("--form", choices=["grid", "polytopic"], default="grid",
                   help="grid: gridded Theorem 2 (default grid); polytopic: grid-free whole-box "
                        "design with one robust gain")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_synthesize)
    t = subparsers.add_parser("synthesize-2dof",
                              help="lpv-2dof: derived bounds, delay bands, certified band gains "
                                   "-> design file")
    t.add_argument("--out", default=str(DEFAULT_TWO_DOF_DESIGN_PATH),
                   help="output design JSON (default: the shipped file)")
    t.add_argument("--no-margins", action="store_true",
                   help="skip the rho-margin bisections (the out-of-box K policy record)")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=_synthesize_2dof)
    m = subparsers.add_parser("synthesize-imc",
                              help="lpv-imc: delay-rate bound, small-gain certificate, frozen "
                                   "sampled-loop checks -> design file")
    m.add_argument("--out", default=str(DEFAULT_IMC_DESIGN_PATH),
                   help="output design JSON (default: the shipped file)")
    m.set_defaults(func=_synthesize_imc)
    a = subparsers.add_parser("analyze", help="Theorem 1 certificate of a gain grid")
    a.add_argument("--gains", default=None, help="gain-grid file (default: the shipped grid)")
    a.add_argument("--config", default=None,
                   help="synthesis config for bounds/weights (default: the file's own config)")
    a.add_argument("--no-fine", action="store_true", help="skip the fine-grid re-check")
    a.set_defaults(func=_analyze)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gain_synthesis")
    sub = parser.add_subparsers(dest="command", required=True)
    add_subcommands(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except MapTestbedConfigError as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return 2

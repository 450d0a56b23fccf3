"""PNG figures of runs: MAP vs reference and infusion (like the paper's Figs. 3, 5, 6), scheduling
parameters, the scheduling estimator's estimates against the truth, and the output-disturbance
profile (like Fig. 4)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from scenarios.engine.metrics import Series, scheduled_on_estimator  # noqa: E402

COLORS = {"lpv": "tab:blue", "pi": "tab:red", "manual": "tab:green", "smith-pi": "tab:purple",
          "lpv-2dof": "tab:cyan", "pi-scheduled": "tab:olive", "lpv-imc": "tab:brown"}


def label_color(label: str, index: int) -> str:
    """The colour of a run labelled by its law's display name (``display_name``), else ``C<index>``."""
    from lpv_controller_node.registry import display_name

    names = sorted(((display_name(k), c) for k, c in COLORS.items()), key=lambda x: -len(x[0]))
    return next((c for name, c in names if label == name or label.startswith(name + " ")),
                f"C{index}")


def _minutes(t_s: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(t_s, dtype=float) / 60.0


def plot_run(series: Series, title: str, out_dir: Path, controller_kind: str) -> list[Path]:
    """Write ``map_infusion.png`` and ``scheduling.png`` for one run, and ``estimation.png``
    when it was scheduled on the estimator; return their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    t = _minutes(series["t_s"])
    color = COLORS.get(controller_kind, "tab:blue")
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax1.plot(t, series["map_mmhg"], color=color, alpha=0.35, lw=0.7, label="measured MAP")
    ax1.plot(t, series["map_true_mmhg"], color=color, lw=1.5, label=f"MAP ({controller_kind})")
    ax1.step(t, series["reference_mmhg"], "k--", where="post", lw=1.2, label="reference")
    ax1.set_ylabel("MAP [mmHg]")
    ax1.grid(alpha=0.3)
    ax1.legend(loc="best", fontsize=8)
    ax1.set_title(title)
    ax2.step(t, series["infusion_ml_per_h"], color=color, where="post", lw=1.2)
    ax2.set_ylabel("phenylephrine [ml/h]")
    ax2.set_xlabel("time [min]")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    p1 = out_dir / "map_infusion.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(4, 1, figsize=(9, 7), sharex=True)
    for ax, key, est, label in (
        (axes[0], "K_mmhg_h_per_ml", "K_est_mmhg_h_per_ml", "K [mmHg h/ml]"),
        (axes[1], "T_s", "T_est_s", "T [s]"),
        (axes[2], "tau_s", "tau_est_s", "tau [s]"),
    ):
        ax.plot(t, series[key], color="k", lw=1.2, label="true")
        if est in series and not np.allclose(series[est], series[key]):
            ax.plot(t, series[est], color="tab:orange", lw=1.0, ls="--", label="estimate")
            ax.legend(fontsize=8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[3].plot(t, series["output_disturbance_mmhg"], color="tab:purple", lw=1.2)
    axes[3].set_ylabel("d_o [mmHg]")
    axes[3].set_xlabel("time [min]")
    axes[3].grid(alpha=0.3)
    axes[0].set_title(f"{title}: scheduling parameters and output disturbance")
    fig.tight_layout()
    p2 = out_dir / "scheduling.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    if scheduled_on_estimator(series):
        return [p1, p2, plot_estimation(series, title, out_dir / "estimation.png")]
    return [p1, p2]


def plot_estimation(series: Series, title: str, path: Path) -> Path:
    """The estimates of K, T, tau (what the controller was scheduled on) against the truth,
    with their +-2 sd bands, and the delivered rate that excited them."""
    path.parent.mkdir(parents=True, exist_ok=True)
    t = _minutes(series["t_s"])
    fig, axes = plt.subplots(4, 1, figsize=(9, 8.5), sharex=True)
    for ax, key, est, sd, label in (
        (axes[0], "K_mmhg_h_per_ml", "K_est_mmhg_h_per_ml", "K_sd_mmhg_h_per_ml", "K [mmHg h/ml]"),
        (axes[1], "T_s", "T_est_s", "T_sd_s", "T [s]"),
        (axes[2], "tau_s", "tau_est_s", "tau_sd_s", "tau [s]"),
    ):
        mid, half = np.asarray(series[est], dtype=float), 2.0 * np.asarray(series[sd], dtype=float)
        ax.fill_between(t, mid - half, mid + half, color="tab:orange", alpha=0.25, lw=0,
                        label="estimate +- 2 sd")
        ax.plot(t, mid, color="tab:orange", lw=1.1, label="estimate")
        ax.plot(t, series[key], color="k", lw=1.2, ls="--", label="true")
        lo, hi = np.nanpercentile(np.concatenate([series[key], mid]), [0.5, 99.5])
        pad = 0.25 * max(hi - lo, 1e-3 * max(abs(hi), 1.0))
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    axes[3].step(t, series["delivered_ml_per_h"], color="tab:blue", where="post", lw=1.0)
    axes[3].set_ylabel("delivered [ml/h]")
    axes[3].set_xlabel("time [min]")
    axes[3].grid(alpha=0.3)
    axes[0].set_title(f"{title}: scheduling estimates vs truth")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_comparison(runs: Sequence[tuple[str, Series]], title: str, path: Path) -> Path:
    """Overlay several runs (label, series) in one MAP + infusion figure."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ref_drawn = False
    for i, (label, s) in enumerate(runs):
        t = _minutes(s["t_s"])
        color = label_color(label, i)
        ax1.plot(t, s["map_true_mmhg"], color=color, lw=1.5, label=label)
        if not ref_drawn:
            ax1.step(t, s["reference_mmhg"], "k--", where="post", lw=1.2, label="reference")
            ref_drawn = True
        ax2.step(t, s["infusion_ml_per_h"], color=color, where="post", lw=1.2, label=label)
    ax1.set_ylabel("MAP [mmHg]")
    ax1.set_title(title)
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.set_ylabel("phenylephrine [ml/h]")
    ax2.set_xlabel("time [min]")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_disturbance(t_s: NDArray[np.float64], components: Sequence[tuple[str, NDArray[np.float64]]],
                     title: str, path: Path) -> Path:
    """The output-disturbance profile by component and in total (like the paper's Fig. 4)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(9, 3.2))
    t = _minutes(t_s)
    total = np.zeros_like(t)
    for label, values in components:
        ax.plot(t, values, lw=1.0, label=label)
        total = total + values
    ax.plot(t, total, "k", lw=1.6, label="total d_o")
    ax.set_xlabel("time [min]")
    ax.set_ylabel("d_o [mmHg]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

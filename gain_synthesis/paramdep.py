"""Quadratic parameter dependence of the decision variables (Remark 1) and the design grid.

M(rho) = M0 + sum_i rho_i M_i1 + 1/2 sum_i rho_i^2 M_i2 (Remark 1), written in normalized
coordinates s_i = (rho_i - c_i) / h_i in [-1, 1] (an affine change of variable keeps the same
function class and improves conditioning). dM/dt = sum_i (M_i1 + s_i M_i2) * rho_i' / h_i.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

PARAM_NAMES = ("K", "T", "tau")


def coef_keys(deps: tuple[int, ...]) -> list[str]:
    """Names of the coefficient matrices for a dependence on the parameters ``deps``."""
    keys = ["0"]
    for i in deps:
        keys += [f"1_{i}", f"2_{i}"]
    return keys


def eval_param(coefs: dict[str, Any], deps: tuple[int, ...], s: tuple[float, ...]) -> Any:
    """M(s) of Remark 1 (works for cvxpy expressions and numpy arrays)."""
    out = coefs["0"]
    for i in deps:
        out = out + float(s[i]) * coefs[f"1_{i}"] + (0.5 * float(s[i]) ** 2) * coefs[f"2_{i}"]
    return out


def eval_deriv(
    coefs: dict[str, Any], deps: tuple[int, ...], s: tuple[float, ...], sdot: tuple[float, ...]
) -> Any:
    """dM/dt = sum_i s_i' dM/ds_i; zero matrix when M is constant."""
    out: Any = 0.0 * coefs["0"] if isinstance(coefs["0"], np.ndarray) else None
    for i in deps:
        term = float(sdot[i]) * coefs[f"1_{i}"] + float(sdot[i] * s[i]) * coefs[f"2_{i}"]
        out = term if out is None else out + term
    if out is None:
        return np.zeros(coefs["0"].shape)
    return out


@dataclass(frozen=True)
class DesignGrid:
    """Design grid over the box in physical and normalized coordinates.

    ``axes`` are the physical node values per parameter (K [mmHg h/ml], T [s], tau [s]); an axis
    of length 1 means the LMI does not depend on that parameter.
    """

    box: tuple[tuple[float, float], ...]
    axes: tuple[tuple[float, ...], ...]

    @property
    def center(self) -> tuple[float, ...]:
        return tuple(0.5 * (lo + hi) for lo, hi in self.box)

    @property
    def half_range(self) -> tuple[float, ...]:
        return tuple(0.5 * (hi - lo) for lo, hi in self.box)

    def normalize(self, rho: tuple[float, ...]) -> tuple[float, ...]:
        return tuple((r - c) / h for r, c, h in zip(rho, self.center, self.half_range, strict=True))

    def nodes(self) -> list[tuple[tuple[int, ...], tuple[float, ...]]]:
        """All (index, rho) pairs of the grid."""
        out = []
        for idx in itertools.product(*(range(len(a)) for a in self.axes)):
            out.append((idx, tuple(self.axes[i][j] for i, j in enumerate(idx))))
        return out


def make_grid(
    box: tuple[tuple[float, float], ...], points: tuple[int, ...]
) -> DesignGrid:
    """Uniform grid with ``points[i]`` nodes on parameter i (1 node: the box centre... or lo)."""
    axes: list[tuple[float, ...]] = []
    for (lo, hi), k in zip(box, points, strict=True):
        if k == 1:
            axes.append((0.5 * (lo + hi),))
        else:
            axes.append(tuple(float(v) for v in np.linspace(lo, hi, k)))
    return DesignGrid(box=box, axes=tuple(axes))


def rate_vertices(
    deps: tuple[int, ...], rates_scaled: tuple[float, ...], half_range: tuple[float, ...]
) -> list[tuple[float, ...]]:
    """Vertices of the normalized-rate box s' (only for parameters something depends on).

    Parameters no matrix depends on contribute no distinct vertices (their rate never enters).
    """
    n = len(rates_scaled)
    verts = []
    for signs in itertools.product((-1.0, 1.0), repeat=len(deps)):
        sd = [0.0] * n
        for sign, i in zip(signs, deps, strict=True):
            sd[i] = sign * rates_scaled[i] / half_range[i]
        verts.append(tuple(sd))
    return verts

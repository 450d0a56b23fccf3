"""Numbers, Markdown tables and JSON values for the result folders and the generated documents.

One home for what every report writes (``summary.md``, ``metrics.json``, the live view's JSON,
``map-testbed report``, the studies' pages under ``docs/``): a number with significant digits
(:func:`sig`), with fixed decimals (:func:`fixed`), as a percentage (:func:`percent`), an interval
(:func:`interval`), a Markdown table (:func:`md_table`) and a value JSON can hold
(:func:`jsonable`: NaN and inf become ``null``). A value that is missing (``None``) or not finite
(a metric not reached, a design not certified) is written as the caller's ``missing`` text; each
report says what it means there.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

#: The default text of a missing or non-finite value: "not reached".
NOT_REACHED = "n/r"


def _finite(x: object) -> float | None:
    """``x`` as a float, or None if it is missing or not finite (``ValueError``/``TypeError``
    if it is not a number)."""
    if x is None:
        return None
    v = float(x)  # type: ignore[arg-type]
    return v if math.isfinite(v) else None


def sig(x: object, digits: int = 4, missing: str = NOT_REACHED) -> str:
    """``x`` with ``digits`` significant digits (``format(x, '.4g')``).

    ``missing`` for None, NaN and inf (also written as text, ``"inf"``: how a design file
    records a gamma that is not certified); an integer as it is (a count is never rounded);
    anything else ``float`` does not take (text) as ``str(x)``.
    """
    if isinstance(x, numbers.Integral):
        return str(x)
    try:
        v = _finite(x)
    except (TypeError, ValueError):
        return str(x)
    return missing if v is None else f"{v:.{digits}g}"


def fixed(x: float | None, digits: int = 1, missing: str = "-") -> str:
    """``x`` with ``digits`` decimals (``format(x, '.1f')``); ``missing`` for None, NaN, inf."""
    v = _finite(x)
    return missing if v is None else f"{v:.{digits}f}"


def percent(fraction: float | None, digits: int = 0, missing: str = NOT_REACHED) -> str:
    """A fraction as a percentage with ``digits`` decimals (0.953 -> ``'95%'``)."""
    v = _finite(fraction)
    return missing if v is None else f"{v:.{digits}%}"


def interval(bounds: Sequence[Any], digits: int = 4, missing: str = NOT_REACHED) -> str:
    """``[lo, hi]`` with :func:`sig` of each end."""
    lo, hi = bounds[0], bounds[1]
    return f"[{sig(lo, digits, missing)}, {sig(hi, digits, missing)}]"


def md_row(cells: Iterable[object]) -> str:
    """One Markdown table row: ``| a | b |``."""
    return "| " + " | ".join(str(c) for c in cells) + " |"


def md_table(header: Sequence[str], rows: Iterable[Iterable[object]] = ()) -> list[str]:
    """The lines of a Markdown table: the header, the separator, one line per row (cells as
    text; format numbers before)."""
    return [md_row(header), "|" + "---|" * len(header), *(md_row(r) for r in rows)]


def jsonable(obj: Any) -> Any:
    """``obj`` with every value JSON can hold: NaN and inf become None (``null``), numpy scalars
    Python numbers, tuples lists, keys text; nested dicts and lists are walked."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer | np.bool_):
        return obj.item()
    return obj

"""Numbers as the command line shows them: four significant digits, no float noise
(``1.15``, not ``1.1500000000000001``), no exponent between 1e-4 and 1e6, and words for
what is not a number (``never`` for a joint that did not settle)."""

from __future__ import annotations

import math
from collections.abc import Iterable

SIGNIFICANT = 4
"""Significant digits shown."""


def number(value: float | None, *, none: str = "n/a") -> str:
    """One value: ``none`` for None, ``inf``/``-inf``/``nan`` as such, 0 as ``0``,
    1e-4 <= |v| < 1e6 in fixed point with :data:`SIGNIFICANT` digits and no trailing
    zeros, anything else in exponent form."""
    if value is None:
        return none
    v = float(value)
    if not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if v == 0:
        return "0"
    magnitude = abs(v)
    if 1e-4 <= magnitude < 1e6:
        decimals = max(0, SIGNIFICANT - 1 - math.floor(math.log10(magnitude)))
        text = f"{v:.{decimals}f}"
        if "." in text:
            text = text.rstrip("0").rstrip(".")
        return "0" if text in ("-0", "0") else text
    mantissa, exponent = f"{v:.{SIGNIFICANT - 1}e}".split("e")
    if "." in mantissa:
        mantissa = mantissa.rstrip("0").rstrip(".")
    return f"{mantissa}e{int(exponent)}"


def values(items: Iterable[float | None], *, none: str = "n/a") -> str:
    """A vector as ``[a, b, ...]``, each item by :func:`number`."""
    return "[" + ", ".join(number(v, none=none) for v in items) + "]"

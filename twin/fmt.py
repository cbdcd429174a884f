"""Numbers in words for reports and messages: true minus signs, '–' for unknown values."""

from __future__ import annotations

import math

MINUS = "\u2212"


def num(x, fmt: str = ".1f") -> str:
    """A number with a true minus sign; '–' for None / NaN, '∞' for infinities."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return "–"
    if math.isnan(x):
        return "–"
    if math.isinf(x):
        return "∞" if x > 0 else f"{MINUS}∞"
    s = format(x, fmt)
    if s.startswith("-"):
        s = s[1:] if float(s) == 0.0 else MINUS + s[1:]      # no "-0.0"
    return s


def sig(x, digits: int = 2) -> str:
    """``digits`` significant digits (manipulability, costs)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return "–"
    if not math.isfinite(x):
        return num(x)
    if x == 0:
        return "0"
    if abs(x) < 1e-4 or abs(x) >= 1e5:
        return num(x, f".{digits - 1}e")
    d = max(digits - 1 - int(math.floor(math.log10(abs(x)))), 0)
    return num(x, f".{d}f")


def mm(x_m, fmt: str = ".1f") -> str:
    """A length given in m, in mm."""
    try:
        return f"{num(1e3 * float(x_m), fmt)} mm"
    except (TypeError, ValueError):
        return "–"


def margin_mm(x_m) -> str:
    """A safety margin given in m, in mm without trailing zeros (5 mm, 2.5 mm)."""
    try:
        return f"{1e3 * float(x_m):g} mm"
    except (TypeError, ValueError):
        return "–"

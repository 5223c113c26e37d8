"""The report's first lines: the verdict (ok, uncertain, failed), its reasons and the 95 % uncertainty.

Drawn from ``summary["quality"]``::

    {"verdict": "ok" | "uncertain" | "failed", "reasons": [{"code": .., "message": ..} or a string, ...],
     "uncertainty_95": {"x_cm": .., "y_cm": .., "z_cm": .., "roll_deg": .., "pitch_deg": .., "yaw_deg": ..}}

A summary without ``quality`` gets no banner (and no empty box).
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping
from typing import Any

VERDICT_COLOURS = {"ok": ("#e7f5e9", "#2e7d32"), "uncertain": ("#fff4e0", "#b26a00"), "failed": ("#fdecea", "#c62828")}
"""``verdict: (background, border and text)``: green, amber, red."""
UNKNOWN_COLOURS = ("#f0f0f0", "#555555")
UNCERTAINTY_AXES = (
    ("x_cm", "x (cm)"),
    ("y_cm", "y (cm)"),
    ("z_cm", "z (cm)"),
    ("roll_deg", "roll (deg)"),
    ("pitch_deg", "pitch (deg)"),
    ("yaw_deg", "yaw (deg)"),
)
BANNER_STYLE = ".verdict{border:3px solid;border-radius:6px;padding:.6em 1em;margin:1em 0}.verdict h2{margin:.2em 0}"


def _half_width(value: Any) -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "n/a"
    if math.isnan(v):
        return "n/a"
    return "unbounded" if math.isinf(v) else f"&plusmn; {v:.3g}"


def _reason(reason: Any) -> str:
    """A reason as an HTML list item: its message, its code in grey (a plain string as it is)."""
    if isinstance(reason, Mapping):
        code = f" <span class='note'>({html.escape(str(reason['code']))})</span>" if reason.get("code") else ""
        return f"<li>{html.escape(str(reason.get('message', '')))}{code}</li>"
    return f"<li>{html.escape(str(reason))}</li>"


def verdict_banner(quality: Mapping[str, Any] | None) -> str:
    """The HTML banner of ``quality`` (see the module's docstring); ``""`` when it is None."""
    if quality is None:
        return ""
    verdict = str(quality.get("verdict", "unknown"))
    background, colour = VERDICT_COLOURS.get(verdict, UNKNOWN_COLOURS)
    parts = [
        f"<div class='verdict verdict-{html.escape(verdict)}' style='background:{background};"
        f"border-color:{colour}'><h2 style='color:{colour}'>Verdict: {html.escape(verdict.upper())}</h2>"
    ]
    reasons = list(quality.get("reasons") or [])
    if reasons:
        parts.append("<ul>" + "".join(_reason(r) for r in reasons) + "</ul>")
    widths = quality.get("uncertainty_95")
    if widths:
        head = "".join(f"<th>{name}</th>" for _, name in UNCERTAINTY_AXES)
        cells = "".join(f"<td>{_half_width(widths.get(key))}</td>" for key, _ in UNCERTAINTY_AXES)
        parts.append(
            "<p>95 % uncertainty of the result, per axis (half-widths of the paper's errors; "
            f"meant to hold the truth in 95 % of cases):</p><table><tr>{head}</tr><tr>{cells}</tr></table>"
        )
    parts.append("</div>")
    return "".join(parts)


__all__ = ["BANNER_STYLE", "UNCERTAINTY_AXES", "VERDICT_COLOURS", "verdict_banner"]

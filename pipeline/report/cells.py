"""How the report writes numbers and tables: a value beside its std, typeset minus signs, numbers
right-aligned, angle names (pipeline/report/sections.py and summary.py build with these)."""

from __future__ import annotations

import html
import numbers
import re

import numpy as np

_NUMBER = re.compile(r"^[−-]?\d[\d.]*[+*]?( ± [\d.]+)?$")  # a formatted number: right-aligned like the others
LABEL = {"theta1": "θ1", "psi1": "ψ1", "theta2": "θ2", "psi2": "ψ2"}  # the tables' and figures' angle names


def fmt(x, digits: int = 3) -> str:
    """A number for a table cell: NaN/None as an en dash, others to ``digits`` significant figures."""
    if x is None or (isinstance(x, numbers.Real) and not np.isfinite(x)):
        return "–"
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return html.escape(str(x))
    if isinstance(x, numbers.Integral) or (float(x).is_integer() and abs(x) < 1e6):
        return _minus(f"{int(x)}")  # counts (frames, detections) in full, never as 1e+03
    return _minus(f"{x:.{digits}g}")


def _minus(text: str) -> str:
    """A typeset minus sign (U+2212) in place of the hyphen of a formatted number."""
    return text.replace("-", "−")


def pm(value, std) -> tuple[str, str]:
    """(value, std) as table cells: the std to two significant figures and the value to the same
    decimal place, so that neither hides the other (K_l 0.49953 ± 0.000949 reads 0.49953, 0.00095)."""
    if value is None or std is None or not np.isfinite(std) or std <= 0:
        return fmt(value, 4), fmt(std)
    decimals = int(1 - np.floor(np.log10(std)))
    if decimals > 8 or abs(value) >= 1e6:  # far from a table's scale: significant figures instead
        return fmt(value, 6), fmt(std, 2)
    places = max(decimals, 0)
    return _minus(f"{value:.{places}f}"), _minus(f"{std:.{places}f}")


def table(headers: list[str], rows: list[list], cls: str = "") -> str:
    """An HTML table; cells are formatted with :func:`fmt` unless already str (then escaped)."""
    cell = lambda v: (f'<td class="num">{html.escape(v)}</td>' if _NUMBER.match(v) else f"<td>{html.escape(v)}</td>") \
        if isinstance(v, str) else f'<td class="num">{fmt(v)}</td>'  # noqa: E731
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(cell(v) for v in r) + "</tr>" for r in rows)
    return f'<div class="scroll"><table class="{cls}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'


def not_available(what: str, why: str) -> str:
    return f'<p class="na"><strong>{html.escape(what)} not available:</strong> {html.escape(why)}</p>'


def figure(uri: str, caption: str) -> str:
    return f'<figure><img src="{uri}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}</figcaption></figure>'

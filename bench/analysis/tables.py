"""Number formatting and Markdown tables shared by the report and the paper reproduction."""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd


def fmt(value: object, digits: int = 3, spec: str | None = None) -> str:
    """One cell: "—" for missing (None, NaN), "inf", integers as they are, else `digits`
    significant digits (or the format `spec`, e.g. ".2e")."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(value)
    if isinstance(value, (float, np.floating)):
        return format(float(value), spec or f".{digits}g")
    return cell(str(value))


def cell(text: str) -> str:
    """Text safe inside a Markdown table cell: `|` escaped, HTML escaped, one line."""
    return html.escape(text, quote=False).replace("|", "\\|").replace("\n", " ")


def markdown_rows(header: Sequence[str], rows: Sequence[Sequence[object]],
                  fmt_cell: Callable[[object], str] = fmt) -> str:
    """A GitHub Markdown table from a header and rows of values (strings pass as cells)."""
    lines = ["| " + " | ".join(cell(str(h)) for h in header) + " |",
             "|" + "---|" * len(header)]
    for row in rows:
        cells = [cell(v) if isinstance(v, str) else fmt_cell(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_table(frame: pd.DataFrame, fmt: Callable[[object], str] = fmt,
                   index_name: str | None = None) -> str:
    """A DataFrame as a GitHub Markdown table (index as the first column)."""
    head = [index_name or str(frame.index.name or "")] + [str(c) for c in frame.columns]
    rows = [[str(idx), *row.tolist()] for idx, row in frame.iterrows()]
    return markdown_rows(head, rows, fmt)

"""One self-contained HTML report: headings, paragraphs, sortable tables, plots inline.

No external resource (no script, style sheet, font or image is fetched): plots are embedded as
base64 PNG data, the table sorting is a few lines of inline script, and every value written
into the page is HTML-escaped.
"""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bench.analysis.tables import fmt

__all__ = ["markdown_blocks", "render_html", "table_html", "write_html"]

_STYLE = """
body{font-family:system-ui,sans-serif;max-width:1300px;margin:1em auto;padding:0 1em;
color:#222;line-height:1.4}
table{border-collapse:collapse;margin:.5em 0 1.2em;font-size:13px}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:left;vertical-align:top}
th{background:#eef;cursor:pointer;user-select:none}
td.n{text-align:right}
tr:nth-child(even) td{background:#f8f8fb}
img{max-width:100%;border:1px solid #ddd;margin:.5em 0}
pre{background:#f4f4f4;padding:.5em;overflow-x:auto}
"""

# Click a header: sort its table by that column (numbers numerically, else as text); again:
# the other way.
_SCRIPT = """
document.querySelectorAll('table.sortable th').forEach(function(th, col){
 th.addEventListener('click', function(){
  var body = th.closest('table').tBodies[0], rows = Array.from(body.rows);
  var dir = th.dataset.dir === 'asc' ? -1 : 1; th.dataset.dir = dir > 0 ? 'asc' : 'desc';
  var key = function(r){ var t = r.cells[col].textContent.trim();
   var v = parseFloat(t.replace(/[^0-9eE+\\-.]/g, ' ').trim().split(' ')[0]);
   return isNaN(v) ? t : v; };
  rows.sort(function(a, b){ var x = key(a), y = key(b);
   if (typeof x === typeof y) return (x < y ? -1 : x > y ? 1 : 0) * dir;
   return (typeof x === 'number' ? -1 : 1) * dir; });
  rows.forEach(function(r){ body.appendChild(r); });
 });
});
"""

_TEXT_TAGS = ("h1", "h2", "h3", "p", "pre")


def _esc(value: Any) -> str:
    """The value as escaped HTML text (numbers formatted by `fmt`, missing as a dash)."""
    number = value is None or isinstance(value, (bool, int, float, np.bool_, np.number))
    text = fmt(value) if number else str(value)
    return html.escape(text, quote=True)


_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _td(value: Any) -> str:
    """A cell, right-aligned where it holds a number."""
    text = _esc(value)
    return f'<td class="n">{text}</td>' if _NUMBER.match(text) else f"<td>{text}</td>"


def table_html(frame: pd.DataFrame) -> str:
    """A DataFrame as a sortable HTML table (the index as the first column unless it is the
    default 0..n-1 range), every header and cell escaped."""
    show_index = not isinstance(frame.index, pd.RangeIndex) or frame.index.name is not None
    head = ([str(frame.index.name or "")] if show_index else []) + [str(c) for c in
                                                                   frame.columns]
    out = ['<table class="sortable"><thead><tr>']
    out += [f"<th>{_esc(h)}</th>" for h in head]
    out.append("</tr></thead><tbody>")
    for idx, row in frame.iterrows():
        cells = ([idx] if show_index else []) + row.tolist()
        out.append("<tr>" + "".join(_td(v) for v in cells) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _img_html(png_path: str | Path, alt: str = "") -> str:
    path = Path(png_path)
    if not path.is_file():
        raise ValueError(f"no plot at {path}.")
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{_esc(alt or path.stem)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{_esc(alt)}</figcaption></figure>" if alt else
            f'<figure><img alt="{_esc(path.stem)}" src="data:image/png;base64,{data}">'
            "</figure>")


def _block(block: tuple) -> str:
    kind = block[0] if block else None
    if kind in _TEXT_TAGS:
        return f"<{kind}>{_esc(str(block[1]))}</{kind}>"
    if kind == "table":
        return table_html(block[1])
    if kind == "ul":
        return "<ul>" + "".join(f"<li>{_esc(str(item))}</li>" for item in block[1]) + "</ul>"
    if kind == "img":
        return _img_html(block[1], block[2] if len(block) > 2 else "")
    raise ValueError(f"unknown HTML block kind {kind!r}; use one of "
                     f"{', '.join(_TEXT_TAGS)}, ul, table, img.")


def render_html(title: str, blocks: Iterable[tuple]) -> str:
    """The page as a string: blocks ("h1"|"h2"|"h3"|"p"|"pre", text), ("ul", [items]),
    ("table", DataFrame), ("img", png_path[, caption]).

    Raises:
        ValueError: an unknown block kind, or a plot file that does not exist.
    """
    body = "\n".join(_block(tuple(b)) for b in blocks)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{_esc(title)}</title><style>{_STYLE}</style></head>\n<body>\n{body}\n"
            f"<script>{_SCRIPT}</script>\n</body></html>\n")


def write_html(path: str | Path, title: str, blocks: Iterable[tuple]) -> Path:
    """Write `render_html(title, blocks)` to `path` (UTF-8) and return the path.

    Raises:
        ValueError: an unknown block kind, or a plot file that does not exist.
    """
    out = Path(path)
    out.write_text(render_html(title, blocks), encoding="utf-8")
    return out


# --- the report's Markdown as blocks ---------------------------------------------------------
_IMG = re.compile(r"^!\[(.*)\]\((\S+)\)$")
_CELL_SPLIT = re.compile(r"(?<!\\)\|")


def _md_text(text: str) -> str:
    """Markdown cell or line text back to plain text (its HTML escapes and `\\|` undone;
    bold marks dropped): escaped again when written."""
    return html.unescape(text.replace("\\|", "|").replace("**", "")).strip()


def _md_table(lines: list[str]) -> pd.DataFrame:
    rows = [[_md_text(c) for c in _CELL_SPLIT.split(line.strip())[1:-1]] for line in lines]
    head, body = rows[0], [r for r in rows[2:]]
    return pd.DataFrame(body, columns=head)


def markdown_blocks(text: str, folder: str | Path) -> list[tuple]:
    """The blocks of the report's own Markdown (headings, bold titles, paragraphs, bullet
    lists, quotes, GitHub tables, images beside it in `folder`): what `write_html` takes."""
    blocks: list[tuple] = []
    para: list[str] = []
    lines = text.splitlines()

    def flush() -> None:
        if para:
            blocks.append(("p", _md_text(" ".join(para))))
            para.clear()

    i = 0
    while i < len(lines):
        line = lines[i].rstrip()
        kind = _line_kind(line)
        if kind in ("table", "ul"):
            flush()
            j = i
            while j < len(lines) and _line_kind(lines[j].rstrip()) == kind:
                j += 1
            chunk = lines[i:j]
            blocks.append(("table", _md_table(chunk)) if kind == "table" else
                          ("ul", [_md_text(x.strip()[2:]) for x in chunk]))
            i = j
            continue
        if kind == "blank":
            flush()
        elif kind == "text":
            para.append(line.strip().removeprefix("> "))
        else:
            flush()
            blocks.append(_single(kind, line, Path(folder)))
        i += 1
    flush()
    return blocks


def _line_kind(line: str) -> str:
    s = line.strip()
    if not s:
        return "blank"
    if s.startswith("|"):
        return "table"
    if s.startswith("- "):
        return "ul"
    if s.startswith("#"):
        return "heading"
    if _IMG.match(s):
        return "img"
    if s.startswith("**") and s.endswith("**"):
        return "title"
    return "text"


def _single(kind: str, line: str, folder: Path) -> tuple:
    s = line.strip()
    if kind == "heading":
        level = min(len(s) - len(s.lstrip("#")), 3)
        return (f"h{level}", _md_text(s.lstrip("#")))
    if kind == "img":
        alt, name = _IMG.match(s).groups()
        return ("img", folder / name, _md_text(alt))
    return ("h3", _md_text(s))

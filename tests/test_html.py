"""bench.analysis.html: one self-contained page, every value escaped, plots inline, sortable
tables. The tables and the plot here are hand-made TEST DATA."""

from __future__ import annotations

import base64
import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from bench.analysis.html import render_html, write_html  # noqa: E402

EVIL = '<script>alert("x")</script><img src=x onerror=alert(1)>&'


def _png(path):
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [0, 1])
    fig.savefig(path)
    plt.close(fig)
    return path


def test_every_value_is_escaped(tmp_path):
    frame = pd.DataFrame({EVIL: [EVIL, 1.5]}, index=pd.Index([EVIL, "b"], name=EVIL))
    page = render_html(EVIL, [("h1", EVIL), ("h2", EVIL), ("p", EVIL), ("table", frame),
                              ("img", _png(tmp_path / "p.png"), EVIL)])
    assert "alert" in page  # the text is there ...
    assert "<script>alert" not in page and "<img src=x" not in page  # ... but inert
    assert page.count("&lt;script&gt;") >= 7
    assert len(re.findall(r"<script>", page)) == 1  # the page's own sorting script only


def test_self_contained_and_plots_inline(tmp_path):
    png = _png(tmp_path / "plot.png")
    out = write_html(tmp_path / "r.html", "t", [("img", png, "a plot")])
    page = out.read_text()
    assert base64.b64encode(png.read_bytes()).decode() in page
    assert not re.search(r"(src|href)=\"(?!data:)", page)  # nothing fetched
    assert "http" not in page


def test_tables_are_sortable_and_numbers_formatted():
    page = render_html("t", [("table", pd.DataFrame({"a": [3.14159, float("nan")]}))])
    assert '<table class="sortable">' in page and "addEventListener('click'" in page
    assert "<td>3.14</td>" in page and "<td>—</td>" in page
    assert "<th></th>" not in page  # a default index is not shown


def test_bad_blocks_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown HTML block kind"):
        render_html("t", [("script", "x")])
    with pytest.raises(ValueError, match="no plot"):
        render_html("t", [("img", tmp_path / "missing.png")])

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
    assert '<td class="n">3.14</td>' in page and "<td>—</td>" in page
    assert "<th></th>" not in page  # a default index is not shown


def test_bad_blocks_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown HTML block kind"):
        render_html("t", [("script", "x")])
    with pytest.raises(ValueError, match="no plot"):
        render_html("t", [("img", tmp_path / "missing.png")])


def test_markdown_blocks_read_the_reports_own_markdown(tmp_path):
    from bench.analysis.html import markdown_blocks
    from bench.analysis.tables import markdown_table

    png = _png(tmp_path / "p.png")
    frame = pd.DataFrame({"a|b": ["<script>x</script>", "1.5"]}, index=["r1", "r2"])
    text = "\n".join(["# Title", "", "## Part", "", "**A table**", "",
                      markdown_table(frame, index_name="solver"), "", "- one", "- two", "",
                      "Some text", "over two lines.", "", f"![a plot]({png.name})", ""])
    blocks = markdown_blocks(text, tmp_path)
    kinds = [b[0] for b in blocks]
    assert kinds == ["h1", "h2", "h3", "table", "ul", "p", "img"]
    table = blocks[3][1]
    assert list(table.columns) == ["solver", "a|b"]  # the escaped pipe is one column's name
    assert table.iloc[0].tolist() == ["r1", "<script>x</script>"]  # unescaped, once
    assert blocks[4][1] == ["one", "two"] and blocks[5][1] == "Some text over two lines."
    page = render_html("t", blocks)
    assert "&lt;script&gt;x&lt;/script&gt;" in page and "&amp;lt;" not in page

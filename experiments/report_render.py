"""Rendering the report's sections (``rdrl report``) into report.md and one self-contained report.html (no
network: figures inline as base64 PNGs). A section is a heading and blocks: Markdown text, a table or a figure."""

from __future__ import annotations

import base64
import dataclasses
import html
import pathlib
import re

import numpy as np
import pandas as pd


@dataclasses.dataclass
class Figure:
    """One PNG of the report: drawn when the data can fill it, else listed in report.md with what would."""

    file: str
    title: str
    needs: str  # the runs that fill it, shown when it is skipped
    written: bool = False


@dataclasses.dataclass
class Section:
    """A part of report.md and report.html: a heading, then blocks in order.

    A block is Markdown text (``str``; paragraphs, ``- `` lists and ``code`` spans also render in the HTML
    page), a table (``pd.DataFrame``) or a figure (the file name of a :class:`Figure`: inline in the HTML page,
    linked in report.md, or its "not drawn" line when the data could not fill it).
    """

    title: str | None
    blocks: list = dataclasses.field(default_factory=list)
    level: int = 2


def md_table(df: pd.DataFrame) -> str:
    """A Markdown table; floats to 3 decimals, large ones (env steps, AUCs) to whole numbers."""
    if df.empty:
        return "_(no data)_\n"

    def fmt(x):
        if isinstance(x, (float, np.floating)):
            return f"{x:.0f}" if abs(x) >= 1000 or np.isinf(x) else f"{x:.3f}"
        return str(x)

    rows = [[fmt(x) for x in r] for r in df.itertuples(index=False)]
    head = "| " + " | ".join(map(str, df.columns)) + " |\n|" + "---|" * len(df.columns) + "\n"
    return head + "".join("| " + " | ".join(r) + " |\n" for r in rows)


def render_md(sections: list[Section], figures: dict) -> str:
    md = []
    for s in sections:
        if s.title is not None:
            md.append(("\n" if md else "") + "#" * s.level + f" {s.title}\n")
        for b in s.blocks:
            if isinstance(b, pd.DataFrame):
                md.append(md_table(b))
            elif isinstance(b, str) and b in figures:
                f = figures[b]
                md.append(
                    f"\n![{f.title}]({f.file})\n\n"
                    if f.written
                    else f"\n_Figure `{f.file}` not drawn: it needs {f.needs}._\n\n"
                )
            else:
                md.append(b)
    return "".join(md)


def _inline_html(text: str) -> str:
    """Markdown's `code` spans and _emphasis_ as HTML, everything else escaped."""
    parts = text.split("`")
    out = []
    for i, p in enumerate(parts):
        if i % 2:
            out.append(f"<code>{html.escape(p)}</code>")
        else:
            out.append(re.sub(r"(?<![\w])_([^_]+)_(?![\w])", r"<em>\1</em>", html.escape(p)))
    return "".join(out)


def _text_html(text: str) -> str:
    """Paragraphs, ``- `` lists and Markdown tables of a text block as HTML."""
    out, items, table = [], [], []

    def flush():
        if items:
            out.append("<ul>" + "".join(f"<li>{_inline_html(i)}</li>" for i in items) + "</ul>")
            items.clear()
        if table:
            rows = [[c.strip() for c in r.strip().strip("|").split("|")] for r in table if not r.startswith("|---")]
            head, body = rows[0], rows[1:]
            out.append(
                "<table><thead><tr>" + "".join(f"<th>{_inline_html(c)}</th>" for c in head) + "</tr></thead>"
                "<tbody>"
                + "".join("<tr>" + "".join(f"<td>{_inline_html(c)}</td>" for c in r) + "</tr>" for r in body)
                + "</tbody></table>"
            )
            table.clear()

    for para in re.split(r"\n\s*\n", text.strip("\n")):
        for line in para.splitlines():
            if line.startswith("- "):
                items.append(line[2:])
            elif line.startswith("|"):
                table.append(line)
            else:
                flush()
                if line.strip():
                    out.append(f"<p>{_inline_html(line)}</p>")
        flush()
    return "\n".join(out)


HTML_STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; max-width: 1150px; margin: 2em auto;
       padding: 0 1em; color: #222; line-height: 1.45; }
h1 { border-bottom: 2px solid #444; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f0f0f0; } td:first-child, th:first-child { text-align: left; }
tr:nth-child(even) td { background: #fafafa; }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #555; } code { background: #f3f3f3; padding: 0 0.2em; }
p.skipped { color: #777; font-style: italic; }
"""


def render_html(sections: list[Section], figures: dict, out: pathlib.Path) -> str:
    """One self-contained page: the same sections, tables as HTML, figures inline as base64 PNGs."""
    body = []
    for s in sections:
        if s.title is not None:
            body.append(f"<h{s.level}>{_inline_html(s.title)}</h{s.level}>")
        for b in s.blocks:
            if isinstance(b, pd.DataFrame):
                b = md_table(b)
            if isinstance(b, str) and b in figures:
                f = figures[b]
                if f.written:
                    data = base64.b64encode((out / f.file).read_bytes()).decode("ascii")
                    body.append(
                        f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(f.title)}">'
                        f"<figcaption>{html.escape(f.title)} (<code>{f.file}</code>)</figcaption></figure>"
                    )
                else:
                    body.append(
                        f'<p class="skipped">Figure <code>{f.file}</code> not drawn: it needs '
                        f"{_inline_html(f.needs)}.</p>"
                    )
            else:
                body.append(_text_html(b))
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        "<title>Rainbow-DemoRL report</title>"
        f"<style>{HTML_STYLE}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )

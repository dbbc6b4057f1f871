"""Rendering: one list of blocks written as Markdown and as a self-contained HTML page.

``Doc`` collects headings, paragraphs, lists, tables and figures; ``markdown()`` links
the figures (``figures/NAME.png`` beside ``report.md``), ``html(title, base)`` embeds
each figure as a ``data:image/png;base64`` URI read from ``base`` so the HTML page can be
mailed or attached to an issue alone (the PNGs stay beside it as well). The value
formatters (``fmt``, ``label``, ``lengths``) live here too: every table uses them.
"""

from __future__ import annotations

import base64
import html as _html
import json
import mimetypes
import re
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Doc", "fmt", "label", "lengths", "inline_html", "data_uri"]


# --- values -------------------------------------------------------------------------------
def fmt(v: Any, nd: int = 2) -> str:
    """A number with ``nd`` decimals ("–" for missing or non-finite; tiny values in e-notation)."""
    if v is None:
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not np.isfinite(x):
        return "–"
    if x != 0 and abs(x) < 10 ** (-nd):
        return f"{x:.2e}"
    return f"{x:.{nd}f}"


def label(v: Any) -> str:
    """A data label (``kitti/07[0:80]``) or a list of them, for captions."""
    if isinstance(v, (list, tuple)):
        return ", ".join(label(x) for x in v)
    if isinstance(v, dict):
        return v.get("label") or v.get("name") or json.dumps(v)
    return str(v)


def lengths(v: Any) -> str:
    """The segment lengths of a table, as stated beside it."""
    if not v:
        return "KITTI devkit default (100-800 m)"
    try:
        return ", ".join(f"{float(x):g}" for x in v) + " m"
    except (TypeError, ValueError):
        return str(v)


# --- document ---------------------------------------------------------------------------------
class Doc:
    """Blocks rendered to Markdown and HTML from one description."""

    def __init__(self) -> None:
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def ul(self, items: list[str]) -> None:
        self.blocks.append(("ul", list(items)))

    def table(self, header: list[str], rows: list[list[str]], caption: str | None = None,
              groups: list[tuple[str, int]] | None = None) -> None:
        """A table; ``groups`` = ``[(title, n_columns), ...]`` over the header (a column group row in
        HTML; in Markdown each grouped column's header is prefixed with its group's title)."""
        self.blocks.append(("table", list(header), [list(r) for r in rows], caption, groups))

    def img(self, rel: str, caption: str) -> None:
        """A figure, ``rel`` relative to the report folder."""
        self.blocks.append(("img", rel, caption))

    def pre(self, text: str) -> None:
        self.blocks.append(("pre", text))

    def images(self) -> list[str]:
        return [b[1] for b in self.blocks if b[0] == "img"]

    # ------------------------------------------------------------------ Markdown
    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            k = b[0]
            if k == "h":
                out.append("#" * b[1] + " " + b[2])
            elif k == "p":
                out.append(b[1])
            elif k == "ul":
                out.append("\n".join(f"- {x}" for x in b[1]))
            elif k == "table":
                _, header, rows, cap, groups = b
                header = _grouped_header(header, groups)
                lines = []
                if cap:
                    lines.append(f"*{cap}*\n")
                lines.append("| " + " | ".join(_md_cell(c) for c in header) + " |")
                lines.append("| " + " | ".join("---" for _ in header) + " |")
                lines += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in rows]
                out.append("\n".join(lines))
            elif k == "img":
                alt = b[2].replace("[", "(").replace("]", ")")
                out.append(f"![{alt}]({b[1]})\n\n*{b[2]}*")
            elif k == "pre":
                out.append("```\n" + b[1].rstrip("\n") + "\n```")
        return "\n\n".join(out) + "\n"

    # ------------------------------------------------------------------ HTML
    def html(self, title: str, base: str | Path) -> str:
        """The page; every figure is read from ``base / rel`` and embedded as a data URI
        (a figure that cannot be read is named in its caption, never linked)."""
        e = _html.escape
        body = []
        for b in self.blocks:
            k = b[0]
            if k == "h":
                body.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
            elif k == "p":
                body.append(f"<p>{inline_html(b[1])}</p>")
            elif k == "ul":
                body.append("<ul>" + "".join(f"<li>{inline_html(x)}</li>" for x in b[1]) + "</ul>")
            elif k == "table":
                _, header, rows, cap, groups = b
                t = ["<table>"]
                if cap:
                    t.append(f"<caption>{inline_html(cap)}</caption>")
                if groups:
                    n_free = len(header) - sum(n for _, n in groups)
                    t.append("<tr>" + "".join("<th></th>" for _ in range(n_free))
                             + "".join(f'<th colspan="{n}">{e(g)}</th>' for g, n in groups) + "</tr>")
                t.append("<tr>" + "".join(f"<th>{e(str(c))}</th>" for c in header) + "</tr>")
                t += ["<tr>" + "".join(f"<td>{inline_html(str(c))}</td>" for c in r) + "</tr>" for r in rows]
                t.append("</table>")
                body.append("".join(t))
            elif k == "img":
                uri = data_uri(Path(base) / b[1])
                if uri is None:
                    body.append(f"<p><em>(figure {e(b[1])} could not be read)</em> {inline_html(b[2])}</p>")
                else:
                    body.append(f'<figure><img src="{uri}" alt="{e(b[2])}"><figcaption>{inline_html(b[2])}'
                                f"</figcaption></figure>")
            elif k == "pre":
                body.append(f"<pre>{e(b[1])}</pre>")
        css = ("body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;"
               "line-height:1.45}table{border-collapse:collapse;margin:1em 0;font-size:.92em}"
               "th,td{border:1px solid #bbb;padding:.25em .6em;text-align:right}th{background:#eee}"
               "td:first-child,th:first-child{text-align:left}caption{caption-side:top;text-align:left;"
               "font-style:italic;padding:.3em 0}img{max-width:100%;border:1px solid #ddd}"
               "figure{margin:1em 0}figcaption{font-style:italic;color:#555}pre{background:#f6f6f6;"
               "padding:.6em;overflow:auto;font-size:.85em}code{background:#f2f2f2;padding:0 .2em}")
        return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{e(title)}</title>"
                f"<style>{css}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def _grouped_header(header: list[str], groups: list[tuple[str, int]] | None) -> list[str]:
    if not groups:
        return header
    n_free = len(header) - sum(n for _, n in groups)
    out = list(header[:n_free])
    i = n_free
    for g, n in groups:
        out += [f"{g} {h}" for h in header[i:i + n]]
        i += n
    return out


def _md_cell(c: Any) -> str:
    return str(c).replace("|", "/").replace("\n", " ")


def inline_html(text: str) -> str:
    """Escape, then render `code` and **bold** spans."""
    s = _html.escape(text)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", s)
    return s


def data_uri(path: Path) -> str | None:
    """``data:<type>;base64,...`` of a file, or None when it cannot be read."""
    try:
        raw = Path(path).read_bytes()
    except OSError:
        return None
    mime = mimetypes.guess_type(str(path))[0] or "application/octet-stream"
    return f"data:{mime};base64," + base64.b64encode(raw).decode("ascii")

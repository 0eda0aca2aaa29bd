"""The report as a list of blocks, rendered twice: Markdown (report.md, images linked) and one
self-contained HTML page (report.html, images embedded as base64 data URIs, no other file).

Text in blocks may use two inline marks, **bold** and `code`; HTML escapes everything else.
"""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 2


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Bullets:
    items: tuple[str, ...]


@dataclass(frozen=True)
class Code:
    text: str


@dataclass(frozen=True)
class Table:
    """A table of strings; `bold[i][j]` marks a body cell; `groups` = (title, span) pairs of a
    header row above `header` (HTML only; Markdown has no spanning headers)."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    bold: tuple[tuple[bool, ...], ...] = ()
    caption: str = ""
    groups: tuple[tuple[str, int], ...] = ()
    numeric: bool = True

    def is_bold(self, i: int, j: int) -> bool:
        return bool(self.bold) and bool(self.bold[i][j])


@dataclass(frozen=True)
class Image:
    """A figure; `path` is relative to the report's folder."""

    path: str
    caption: str


Block = Heading | Paragraph | Bullets | Code | Table | Image


def _md_cell(text: str, bold: bool) -> str:
    text = text.replace("|", "\\|").replace("\n", " ")
    return f"**{text}**" if bold and text else text


def _md_table(t: Table) -> str:
    lines = []
    if t.caption:
        lines += [t.caption, ""]
    lines.append("| " + " | ".join(_md_cell(h, False) for h in t.header) + " |")
    lines.append("|" + "|".join(":---" if j == 0 or not t.numeric else "---:"
                                for j in range(len(t.header))) + "|")
    for i, row in enumerate(t.rows):
        lines.append("| " + " | ".join(_md_cell(c, t.is_bold(i, j)) for j, c in enumerate(row))
                     + " |")
    return "\n".join(lines)


def render_markdown(blocks) -> str:
    """Markdown text of the blocks (GitHub pipe tables; images as relative links)."""
    out = []
    for b in blocks:
        if isinstance(b, Heading):
            out.append("#" * b.level + " " + b.text)
        elif isinstance(b, Paragraph):
            out.append(b.text)
        elif isinstance(b, Bullets):
            out.append("\n".join(f"- {item}" for item in b.items))
        elif isinstance(b, Code):
            out.append("```\n" + b.text.rstrip("\n") + "\n```")
        elif isinstance(b, Table):
            out.append(_md_table(b))
        elif isinstance(b, Image):
            out.append(f"![{b.caption}]({b.path})\n\n*{b.caption}*")
        else:
            raise ValueError(f"unknown report block {type(b).__name__}")
    return "\n\n".join(out) + "\n"


def _inline(text: str) -> str:
    """Escape, then turn **x** into <b>x</b> and `x` into <code>x</code>."""
    s = html.escape(text)
    s = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", s)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", s)


def _html_table(t: Table) -> str:
    parts = ["<table>" if t.numeric else '<table class="text">']
    if t.caption:
        parts.append(f"<caption>{_inline(t.caption)}</caption>")
    parts.append("<thead>")
    if t.groups:
        parts.append("<tr>" + "".join(f'<th colspan="{span}">{_inline(title)}</th>'
                                      for title, span in t.groups) + "</tr>")
    parts.append("<tr>" + "".join(f"<th>{_inline(h)}</th>" for h in t.header) + "</tr>")
    parts.append("</thead><tbody>")
    for i, row in enumerate(t.rows):
        cells = []
        for j, c in enumerate(row):
            body = f"<b>{_inline(c)}</b>" if t.is_bold(i, j) and c else _inline(c)
            cells.append(f"<td>{body}</td>")
        parts.append("<tr>" + "".join(cells) + "</tr>")
    parts.append("</tbody></table>")
    return "\n".join(parts)


def _data_uri(path: Path) -> str:
    kinds = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg"}
    kind = kinds.get(path.suffix.lower())
    if kind is None:
        raise ValueError(f"cannot embed {path.name}: allowed image types {sorted(kinds)}")
    return f"data:{kind};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em;
       color: #222; line-height: 1.45; }
h1, h2, h3 { line-height: 1.2; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
table.text th, table.text td { text-align: left; vertical-align: top; }
thead th { background: #f2f2f2; }
caption { caption-side: top; text-align: left; font-style: italic; padding-bottom: 0.3em; }
figure { margin: 1.5em 0; }
figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #444; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
"""


def render_html(blocks, root: Path, title: str) -> str:
    """One HTML page; every Image is read from root / path and embedded as a data URI."""
    body = []
    for b in blocks:
        if isinstance(b, Heading):
            body.append(f"<h{b.level}>{_inline(b.text)}</h{b.level}>")
        elif isinstance(b, Paragraph):
            body.append(f"<p>{_inline(b.text)}</p>")
        elif isinstance(b, Bullets):
            body.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b.items) + "</ul>")
        elif isinstance(b, Code):
            body.append(f"<pre>{html.escape(b.text)}</pre>")
        elif isinstance(b, Table):
            body.append(_html_table(b))
        elif isinstance(b, Image):
            body.append(f'<figure><img alt="{html.escape(b.caption)}" '
                        f'src="{_data_uri(Path(root) / b.path)}">'
                        f"<figcaption>{_inline(b.caption)}</figcaption></figure>")
        else:
            raise ValueError(f"unknown report block {type(b).__name__}")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")

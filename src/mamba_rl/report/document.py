"""A small document model (headings, paragraphs, lists, tables, images) rendered two ways: Markdown with images as
files beside it, and one self-contained HTML page with the images embedded as base64 data URIs.

Text may hold `code` spans (backticks); everything else is plain text, escaped for each format.
"""

from __future__ import annotations

import base64
import html
import os
import re
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Heading:
    text: str
    level: int = 2


@dataclass
class Paragraph:
    text: str


@dataclass
class Bullets:
    items: list[str]


@dataclass
class Cell:
    """A table cell: its main text and smaller lines below it."""

    text: str
    small: list[str] = field(default_factory=list)
    kind: str = ""  # "paper" for the paper's numbers (drawn muted), "" for ours


@dataclass
class Table:
    header: list[str]
    rows: list[list[Cell | str]]
    caption: str = ""
    numeric: bool = True  # columns after the first right-aligned (False: all left-aligned, for text)


@dataclass
class Image:
    path: Path
    alt: str
    caption: str = ""


Block = Heading | Paragraph | Bullets | Table | Image

CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; max-width: 1150px; margin: 24px auto;
       padding: 0 16px; color: #222; line-height: 1.45; }
h1 { font-size: 1.7em; border-bottom: 2px solid #ddd; padding-bottom: 6px; }
h2 { font-size: 1.35em; margin-top: 1.8em; border-bottom: 1px solid #eee; padding-bottom: 4px; }
h3 { font-size: 1.1em; margin-top: 1.3em; }
code { background: #f3f3f3; padding: 1px 4px; border-radius: 3px; font-size: 0.92em; }
table { border-collapse: collapse; margin: 10px 0 4px 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 4px 8px; vertical-align: top; text-align: right; }
th { background: #f5f5f5; text-align: center; }
td:first-child, th:first-child { text-align: left; font-weight: 600; }
table.text td { text-align: left; }
td.paper { color: #777; background: #fafafa; }
td small { display: block; color: #666; font-size: 0.8em; }
.caption { color: #555; font-size: 0.9em; margin: 2px 0 14px 0; }
figure { display: inline-block; vertical-align: top; margin: 12px 16px 20px 0; }
figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.9em; }
"""


def _inline_html(text: str) -> str:
    parts = re.split(r"(`[^`]*`)", text)
    return "".join(f"<code>{html.escape(part[1:-1])}</code>" if part.startswith("`") and part.endswith("`")
                   and len(part) > 1 else html.escape(part) for part in parts)


_MARKDOWN_ESCAPES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", "[": "\\[", "]": "\\]"}


def _inline_markdown(text: str) -> str:
    """Plain text made inert in Markdown: no raw HTML and no links (names in a report come from run files, which
    may come from anywhere); `code` spans are kept, their content is literal in Markdown already."""
    parts = re.split(r"(`[^`]*`)", text)
    return "".join(part if part.startswith("`") and part.endswith("`") and len(part) > 1
                   else "".join(_MARKDOWN_ESCAPES.get(char, char) for char in part) for part in parts)


def _markdown_cell(cell: Cell | str) -> str:
    cell = cell if isinstance(cell, Cell) else Cell(cell)
    text = _inline_markdown(cell.text) + "".join(f"<br><sub>{_inline_markdown(line)}</sub>" for line in cell.small)
    return text.replace("|", "\\|").replace("\n", " ")


def render_markdown(blocks: list[Block], relative_to: Path) -> str:
    """Markdown text; images are linked by their path relative to ``relative_to`` (the .md file's folder)."""
    lines: list[str] = []
    for block in blocks:
        if isinstance(block, Heading):
            lines += ["#" * block.level + " " + _inline_markdown(block.text), ""]
        elif isinstance(block, Paragraph):
            lines += [_inline_markdown(block.text), ""]
        elif isinstance(block, Bullets):
            lines += [f"- {_inline_markdown(item)}" for item in block.items] + [""]
        elif isinstance(block, Table):
            lines.append("| " + " | ".join(_markdown_cell(h) for h in block.header) + " |")
            lines.append("|" + "|".join(["---"] + ["--:" if block.numeric else "---"] * (len(block.header) - 1)) + "|")
            lines += ["| " + " | ".join(_markdown_cell(cell) for cell in row) + " |" for row in block.rows]
            lines += [""] + ([f"*{_inline_markdown(block.caption)}*", ""] if block.caption else [])
        elif isinstance(block, Image):
            link = Path(os.path.relpath(block.path, relative_to)).as_posix()
            caption = [f"*{_inline_markdown(block.caption)}*", ""] if block.caption else []
            lines += [f"![{_inline_markdown(block.alt)}]({link})", ""] + caption
        else:
            raise TypeError(f"unknown block {block!r}")
    return "\n".join(lines).rstrip() + "\n"


def _html_cell(cell: Cell | str, tag: str) -> str:
    cell = cell if isinstance(cell, Cell) else Cell(cell)
    css = f' class="{cell.kind}"' if cell.kind else ""
    small = "".join(f"<small>{_inline_html(line)}</small>" for line in cell.small)
    return f"<{tag}{css}>{_inline_html(cell.text)}{small}</{tag}>"


def png_data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def render_html(blocks: list[Block], title: str) -> str:
    """One self-contained HTML page: inline CSS, images as data URIs, no scripts, no external links."""
    body: list[str] = []
    for block in blocks:
        if isinstance(block, Heading):
            body.append(f"<h{block.level}>{_inline_html(block.text)}</h{block.level}>")
        elif isinstance(block, Paragraph):
            body.append(f"<p>{_inline_html(block.text)}</p>")
        elif isinstance(block, Bullets):
            body.append("<ul>" + "".join(f"<li>{_inline_html(item)}</li>" for item in block.items) + "</ul>")
        elif isinstance(block, Table):
            head = "<tr>" + "".join(_html_cell(h, "th") for h in block.header) + "</tr>"
            rows = "".join("<tr>" + "".join(_html_cell(cell, "td") for cell in row) + "</tr>" for row in block.rows)
            caption = f'<p class="caption">{_inline_html(block.caption)}</p>' if block.caption else ""
            css = "" if block.numeric else ' class="text"'
            body.append(f"<table{css}><thead>{head}</thead><tbody>{rows}</tbody></table>{caption}")
        elif isinstance(block, Image):
            caption = f"<figcaption>{_inline_html(block.caption)}</figcaption>" if block.caption else ""
            body.append(f'<figure><img src="{png_data_uri(block.path)}" alt="{html.escape(block.alt)}">'
                        f"{caption}</figure>")
        else:
            raise TypeError(f"unknown block {block!r}")
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n<title>{html.escape(title)}</title>\n'
            f"<style>{CSS}</style>\n</head>\n<body>\n" + "\n".join(body) + "\n</body>\n</html>\n")

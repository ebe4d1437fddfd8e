"""Plain outputs for people: markdown, HTML and CSV tables, PNG grids, curves and heatmaps, and a
document (:class:`Report`) written once and rendered both as markdown and as one self-contained
HTML page (every figure inline as base64 PNG, tables sortable by a click on their header).

Every figure is built by a ``*_figure`` function that returns the matplotlib figure (so a test
can inspect it with matplotlib's own API: every shown axis and colour bar labelled, titles
inside the canvas) and saved by the matching ``save_*``."""
from __future__ import annotations

import base64
import csv
import html
import re
from pathlib import Path
from typing import Sequence

import numpy as np


def fmt(v, digits: int = 2) -> str:
    if isinstance(v, (float, np.floating)):
        return "nan" if not np.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence], bold_min: bool = False,
                   digits: int = 2, skip_cols: int = 1) -> str:
    """A markdown table; with ``bold_min`` the smallest number of each row is in bold."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for row in rows:
        cells = [fmt(v, digits) for v in row]
        if bold_min:
            nums = [(float(v), j) for j, v in enumerate(row)
                    if j >= skip_cols and isinstance(v, (float, int, np.floating)) and np.isfinite(v)]
            if nums:
                j = min(nums)[1]
                cells[j] = f"**{cells[j]}**"
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def write_csv(path: Path, headers: Sequence[str], rows: Sequence[Sequence]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(headers)
        for row in rows:
            w.writerow([fmt(v, 4) if isinstance(v, (float, np.floating)) else v for v in row])
    return path


def save_figure(fig, path: Path) -> Path:
    """Write a matplotlib figure as PNG (folders made as needed) and free it."""
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def grid(images: np.ndarray, pad: int = 1) -> np.ndarray:
    """``[rows, cols, 28, 28]`` in [0, 1] -> one uint8 mosaic."""
    r, c, h, w = images.shape
    out = np.full((r * (h + pad) + pad, c * (w + pad) + pad), 40, np.uint8)
    for i in range(r):
        for j in range(c):
            y, x = pad + i * (h + pad), pad + j * (w + pad)
            out[y:y + h, x:x + w] = np.round(np.clip(images[i, j], 0, 1) * 255).astype(np.uint8)
    return out


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def grid_figure(panels: dict[str, np.ndarray], title: str, ncols: int = 2, row_labels: Sequence | None = None,
                row_name: str = "", col_name: str = ""):
    """Several mosaics (name -> ``[rows, cols, 28, 28]``) in one figure.  One panel: its name is
    the figure's title alone (no name twice); several: each panel titled by its name under the
    figure's title.  ``row_labels`` mark the rows on the y axis (named ``row_name``);
    ``col_name`` names the x axis (what the columns are)."""
    plt = _plt()
    n = len(panels)
    ncols = min(ncols, n)
    nrows = int(np.ceil(n / ncols))
    r, c = next(iter(panels.values())).shape[:2]
    w = 4.2  # inches per panel; height follows the mosaic's aspect ratio plus title lines
    fig, axes = plt.subplots(nrows, ncols, figsize=(w * ncols, (w * r / c + 0.6) * nrows + 0.6), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, (name, imgs) in zip(axes.flat, panels.items()):
        ax.axis("on")
        ax.imshow(grid(imgs), cmap="gray", vmin=0, vmax=255)
        step = imgs.shape[2] + 1  # the mosaic's pitch: image plus the 1-pixel gap
        ax.set_xticks([])
        if row_labels is not None:
            ax.set_yticks([1 + step * i + imgs.shape[2] / 2 for i in range(r)], [str(v) for v in row_labels],
                          fontsize=7)
        else:
            ax.set_yticks([])
        ax.set_ylabel(row_name, fontsize=8)
        ax.set_xlabel(col_name, fontsize=8)
        for side in ax.spines.values():
            side.set_visible(False)
        if n > 1:
            ax.set_title(name, fontsize=9)
    fig.suptitle(title if n > 1 else f"{next(iter(panels))}: {title}" if title else next(iter(panels)),
                 fontsize=10, wrap=True)
    fig.tight_layout()
    return fig


def save_grid_figure(path: Path, panels: dict[str, np.ndarray], title: str, ncols: int = 2, **kw) -> Path:
    return save_figure(grid_figure(panels, title, ncols, **kw), path)


def curves_figure(curves: dict[str, tuple[Sequence[float], Sequence[float]]], title: str, xlabel: str,
                  ylabel: str):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, (x, y) in curves.items():
        ax.plot(x, y, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10, wrap=True)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def save_curves(path: Path, curves: dict[str, tuple[Sequence[float], Sequence[float]]], title: str,
                xlabel: str, ylabel: str) -> Path:
    return save_figure(curves_figure(curves, title, xlabel, ylabel), path)


def text_colour(rgba) -> str:
    """Black or white, whichever reads better on a cell of colour ``rgba``: black where the cell's
    relative luminance (WCAG 2: ``0.2126 R + 0.7152 G + 0.0722 B`` of the linearised channels)
    is above 0.179, the level where both have the same contrast ratio."""
    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in rgba[:3]]
    return "black" if 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2] > 0.179 else "white"


def heatmap_figure(matrix: np.ndarray, labels: Sequence[str], title: str, xlabel: str, ylabel: str,
                   colour_label: str):
    """A labelled matrix: rows ``ylabel``, columns ``xlabel``, the colour bar ``colour_label``,
    each cell's value written in the colour that reads best on it (:func:`text_colour`)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 6.2))
    im = ax.imshow(matrix, cmap="viridis")
    ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    for i in range(len(labels)):
        for j in range(len(labels)):
            v = matrix[i, j]
            if np.isfinite(v):
                ax.text(j, i, f"{v:.0f}", ha="center", va="center", fontsize=7, color=text_colour(im.cmap(im.norm(v))))
    bar = fig.colorbar(im, ax=ax)
    bar.set_label(colour_label)
    ax.set_title(title, fontsize=10, wrap=True)
    fig.tight_layout()
    return fig


def save_heatmap(path: Path, matrix: np.ndarray, labels: Sequence[str], title: str, xlabel: str = "",
                 ylabel: str = "", colour_label: str = "") -> Path:
    return save_figure(heatmap_figure(matrix, labels, title, xlabel, ylabel, colour_label), path)


# -- a document rendered as markdown and as one self-contained HTML page ----------------------
def _inline_html(text: str) -> str:
    """Markdown's inline ``code`` and **bold** as HTML (the rest escaped)."""
    out = html.escape(text, quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)


_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#1a1a1a;
line-height:1.45}h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.8em}
table{border-collapse:collapse;margin:.8em 0;font-size:.9em}th,td{border:1px solid #bbb;padding:.25em .6em;
text-align:right}th{background:#eef;cursor:pointer;position:sticky;top:0}td:first-child,th:first-child{text-align:left}
tr:nth-child(even) td{background:#f6f6f6}figure{margin:1em 0}img{max-width:100%;height:auto}
figcaption{font-size:.85em;color:#444}code{background:#f0f0f0;padding:0 .2em}nav a{margin-right:1em}"""

# a click on a header sorts the table by that column (numbers as numbers), a second click reverses
_SORT_JS = """document.querySelectorAll('table').forEach(t=>{t.querySelectorAll('th').forEach((th,c)=>{
th.title='sort';th.addEventListener('click',()=>{const b=t.tBodies[0],rows=[...b.rows];
const d=th.dataset.d=-(th.dataset.d||-1);
const v=r=>{const s=r.cells[c].textContent.trim(),x=parseFloat(s);return isNaN(x)?s:x};
rows.sort((p,q)=>{const a=v(p),z=v(q);return (a>z?1:a<z?-1:0)*d});rows.forEach(r=>b.appendChild(r))})})});"""


class Report:
    """A report written once (headings, paragraphs, lists, tables, figures) and rendered as
    markdown (:meth:`markdown`: figures linked by their file names) and as a self-contained HTML
    page (:meth:`html`: every figure inline as a base64 PNG, no file or network fetched)."""

    def __init__(self, base: Path):
        self.base = Path(base)  # figures' paths are relative to it
        self.blocks: list[tuple] = []

    def heading(self, text: str, level: int = 2) -> "Report":
        self.blocks.append(("heading", level, text))
        return self

    def para(self, text: str) -> "Report":
        self.blocks.append(("para", text))
        return self

    def bullets(self, items: Sequence[str]) -> "Report":
        self.blocks.append(("bullets", list(items)))
        return self

    def table(self, headers: Sequence[str], rows: Sequence[Sequence], bold_min: bool = False,
              digits: int = 2) -> "Report":
        self.blocks.append(("table", list(headers), [list(r) for r in rows], bold_min, digits))
        return self

    def figure(self, name: str, caption: str) -> "Report":
        """A PNG at ``base / name`` (it must exist when rendered)."""
        self.blocks.append(("figure", name, caption))
        return self

    def figures(self) -> list[str]:
        return [b[1] for b in self.blocks if b[0] == "figure"]

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            kind = b[0]
            if kind == "heading":
                out += ["#" * b[1] + " " + b[2], ""]
            elif kind == "para":
                out += [b[1], ""]
            elif kind == "bullets":
                out += [f"- {x}" for x in b[1]] + [""]
            elif kind == "table":
                out += [markdown_table(b[1], b[2], bold_min=b[3], digits=b[4]), ""]
            else:
                out += [f"![{b[2]}]({b[1]})", ""]
        return "\n".join(out)

    def html(self, title: str) -> str:
        body, toc = [], []
        for b in self.blocks:
            kind = b[0]
            if kind == "heading":
                anchor = re.sub(r"[^a-z0-9]+", "-", b[2].lower()).strip("-")
                if b[1] == 2:
                    toc.append(f'<a href="#{anchor}">{html.escape(b[2])}</a>')
                body.append(f'<h{b[1]} id="{anchor}">{_inline_html(b[2])}</h{b[1]}>')
            elif kind == "para":
                body.append(f"<p>{_inline_html(b[1])}</p>")
            elif kind == "bullets":
                body.append("<ul>" + "".join(f"<li>{_inline_html(x)}</li>" for x in b[1]) + "</ul>")
            elif kind == "table":
                body.append(html_table(b[1], b[2], bold_min=b[3], digits=b[4]))
            else:
                data = base64.b64encode((self.base / b[1]).read_bytes()).decode("ascii")
                caption = f"{_inline_html(b[2])} (<code>{html.escape(b[1])}</code>)"
                body.append(f'<figure><img alt="{html.escape(b[2])}" src="data:image/png;base64,{data}">'
                            f"<figcaption>{caption}</figcaption></figure>")
        head = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
                f"<style>{_CSS}</style></head><body>")
        nav = f"<nav>{''.join(toc)}</nav>" if toc else ""
        return head + nav + "\n".join(body) + f"<script>{_SORT_JS}</script></body></html>\n"


def html_table(headers: Sequence[str], rows: Sequence[Sequence], bold_min: bool = False, digits: int = 2,
               skip_cols: int = 1) -> str:
    """An HTML table (header row, then the rows; with ``bold_min`` each row's smallest number bold)."""
    out = ["<table><thead><tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in headers) + "</tr></thead><tbody>"]
    for row in rows:
        cells = [html.escape(fmt(v, digits)) for v in row]
        if bold_min:
            nums = [(float(v), j) for j, v in enumerate(row)
                    if j >= skip_cols and isinstance(v, (float, int, np.floating)) and np.isfinite(v)]
            if nums:
                j = min(nums)[1]
                cells[j] = f"<strong>{cells[j]}</strong>"
        out.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    return "".join(out) + "</tbody></table>"

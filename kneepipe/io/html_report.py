"""``report/index.html``: one self-contained page a person opens (tables, Figure 3, QC, provenance).

Everything is inside the file: the tables as HTML, Figure 3 and every picture as embedded PNG
(data URIs; registration QC overlays and trochlea pictures as JPEG thumbnails, each linked to
its full-size file), no
script, no external style sheet or font. The page is byte-reproducible: the same inputs give
the same bytes (no date; the provenance names the kneepipe version and the config hash).
"""

from __future__ import annotations

import base64
import html
import io
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd

#: Width (px) of the registration QC thumbnails.
THUMB_PX = 280

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222;
       line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.6em; } h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.6em 0 0.4em; font-size: 0.85em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.5em; text-align: left; }
th { background: #eee; }
caption { text-align: left; font-weight: bold; padding: 0.3em 0; }
.notes { font-size: 0.8em; color: #555; margin: 0 0 1.2em; }
.flag { background: #fde2e1; } .warning { background: #fff4d6; }
.thumbs { display: flex; flex-wrap: wrap; gap: 6px; }
.thumbs figure { margin: 0; font-size: 0.75em; text-align: center; }
nav a { margin-right: 1em; }
dl { display: grid; grid-template-columns: max-content auto; gap: 0.2em 1em; }
dt { font-weight: bold; }
"""


def png_data_uri(data: bytes) -> str:
    """A PNG as a ``data:`` URI.

    Parameters
    ----------
    data : bytes
        The PNG file's bytes.

    Returns
    -------
    str
        ``"data:image/png;base64,..."``.
    """
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def jpeg_data_uri(data: bytes) -> str:
    """A JPEG as a ``data:`` URI.

    Parameters
    ----------
    data : bytes
        The JPEG file's bytes.

    Returns
    -------
    str
        ``"data:image/jpeg;base64,..."``.
    """
    return "data:image/jpeg;base64," + base64.b64encode(data).decode("ascii")


def thumbnail_jpeg(path: Path, width: int = THUMB_PX) -> bytes:
    """The picture at ``path`` scaled to ``width`` pixels (aspect kept), as JPEG bytes (about
    10 kB: a 100-subject report stays near 10 MB).

    Parameters
    ----------
    path : Path
        A picture PIL can open (PNG of a QC overlay or trochlea picture).
    width : int
        Width of the thumbnail (pixels).

    Returns
    -------
    bytes
        JPEG (quality 80) of the RGB picture resized with Lanczos.
    """
    from PIL import Image

    with Image.open(path) as im:
        im = im.convert("RGB")
        height = max(1, round(im.height * width / im.width))
        small = im.resize((width, height), Image.Resampling.LANCZOS)
        buf = io.BytesIO()
        small.save(buf, format="JPEG", quality=80, optimize=True)
        return buf.getvalue()


def _table_html(table: pd.DataFrame, caption: str, notes: Sequence[str]) -> str:
    if table.empty:
        body = "<p>(no rows)</p>"
    else:
        body = table.to_html(index=False, border=0, escape=True, na_rep="")
        body = re.sub(
            r"<table[^>]*>", lambda m: m.group(0) + f"<caption>{html.escape(caption)}</caption>",
            body, count=1,
        )  # fmt: skip
        caption = ""
    head = f"<p><b>{html.escape(caption)}</b></p>" if caption else ""
    foot = "".join(f"<p class='notes'>{html.escape(n)}</p>" for n in notes)
    return head + body + foot


def _qc_html(qc: pd.DataFrame) -> str:
    if qc.empty:
        return "<p>No flag and no warning.</p>"
    rows = []
    for r in qc.itertuples(index=False):
        cells = "".join(f"<td>{html.escape(str(v))}</td>" for v in r)
        rows.append(f"<tr class='{html.escape(str(r.kind))}'>{cells}</tr>")
    head = "".join(f"<th>{html.escape(c)}</th>" for c in qc.columns)
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"


def write_html_report(
    dest: Path,
    *,
    title: str,
    tables: Mapping[str, tuple[pd.DataFrame, str, Sequence[str]]],
    figure_png: Path | None,
    qc: pd.DataFrame,
    subject_pictures: Mapping[str, Sequence[tuple[str, Path]]],
    provenance: Mapping[str, str],
) -> Path:
    """Write the page.

    Parameters
    ----------
    dest : Path
        ``report/index.html``.
    title : str
        The study's name.
    tables : mapping name -> (table, caption, notes)
        The report tables (:func:`kneepipe.stages.report.build_tables`).
    figure_png : Path or None
        Figure 3.
    qc : pandas.DataFrame
        The QC table (``evaluate/qc.csv``).
    subject_pictures : mapping subject -> sequence of (label, PNG path)
        Registration QC overlays and trochlea pictures per subject (thumbnails, each linking to
        its file relative to ``dest``).
    provenance : mapping str -> str
        What made the report (version, config, config hash, numerics, ...).

    Returns
    -------
    Path
        ``dest``.
    """
    from .atomic import write_text

    dest = Path(dest)
    parts = [
        "<!DOCTYPE html>",
        "<html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}: kneepipe report</title>",
        f"<style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        "<nav><a href='#qc'>Quality control</a><a href='#tables'>Tables</a>"
        "<a href='#figure3'>Figure 3</a><a href='#subjects'>Subjects</a>"
        "<a href='#provenance'>Provenance</a></nav>",
    ]
    n_flags = int((qc["kind"] == "flag").sum()) if len(qc) else 0
    n_warn = int((qc["kind"] == "warning").sum()) if len(qc) else 0
    parts += [
        "<h2 id='qc'>Quality control</h2>",
        f"<p>{n_flags} flag(s), {n_warn} warning(s). A flag at an evaluation pose leaves that "
        "subject's pose out of the statistics; at a calibration pose, the subject "
        "(study.yaml qc.exclude_flagged).</p>",
        _qc_html(qc),
        "<h2 id='tables'>Tables</h2>",
    ]
    for table, caption, notes in tables.values():
        parts.append(_table_html(table, caption, notes))
    parts.append("<h2 id='figure3'>Figure 3</h2>")
    if figure_png is not None and Path(figure_png).is_file():
        uri = png_data_uri(Path(figure_png).read_bytes())
        parts.append(f"<img src='{uri}' alt='Figure 3' style='max-width:100%'>")
    else:
        parts.append("<p>(no figure: no patellofemoral measure in the evaluation)</p>")
    parts.append("<h2 id='subjects'>Subjects</h2>")
    for subject, pictures in subject_pictures.items():
        parts.append(f"<h3>{html.escape(subject)}</h3><div class='thumbs'>")
        for label, path in pictures:
            if not Path(path).is_file():
                continue
            rel = Path("..") / Path(path).relative_to(dest.parent.parent)
            uri = jpeg_data_uri(thumbnail_jpeg(Path(path)))
            parts.append(
                f"<figure><a href='{html.escape(rel.as_posix())}'><img src='{uri}' "
                f"alt='{html.escape(label)}' width='{THUMB_PX}'></a>"
                f"<figcaption>{html.escape(label)}</figcaption></figure>"
            )
        parts.append("</div>")
    parts.append("<h2 id='provenance'>Provenance</h2><dl>")
    for key, value in provenance.items():
        parts.append(f"<dt>{html.escape(key)}</dt><dd>{html.escape(str(value))}</dd>")
    parts.append("</dl></body></html>")
    return write_text(dest, "\n".join(parts) + "\n")

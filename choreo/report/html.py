"""One HTML page from plain blocks, with everything inline (style, images; a small video too).

A page is a title, a subtitle and :class:`Section` s, each a list of blocks: :class:`Facts` (label and
value pairs), :class:`Table`, :class:`Image` (PNG bytes), :class:`Gallery` (images side by side),
:class:`Video` and :class:`Note`. Every text is escaped; images become ``data:image/png;base64`` URIs;
the page loads nothing from the network and runs no script.

Videos (:func:`video_block`): an MP4 of at most :data:`INLINE_VIDEO_MAX_BYTES` is inlined as a
``data:video/mp4`` URI (the page stays one file); a larger one is linked by its path relative to the
page (keep the two side by side), so that a long preview does not make a page of hundreds of MB.
"""

from __future__ import annotations

import base64
import html
import os
from dataclasses import dataclass, field
from pathlib import Path

from choreo.errors import ChoreoError
from choreo.fileio import check_output_path
from choreo.inputs import check_regular_file, read_bytes

INLINE_VIDEO_MAX_BYTES = 16 << 20
"""Largest MP4 (bytes) inlined into a page; a larger one is linked by a relative path."""


@dataclass(frozen=True)
class Facts:
    """Label and value pairs, shown as a two-column list."""

    items: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class Table:
    """A table of text cells; ``group``: rows per group (a rule after each group, 0: none)."""

    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    caption: str = ""
    group: int = 0


@dataclass(frozen=True)
class Image:
    """A PNG (its bytes) with a caption; ``alt`` describes it for a reader that shows no images."""

    png: bytes
    caption: str = ""
    alt: str = ""


@dataclass(frozen=True)
class Gallery:
    """Images side by side (preview stills)."""

    images: tuple[Image, ...]


@dataclass(frozen=True)
class Video:
    """A video: ``src`` a ``data:`` URI or a path relative to the page."""

    src: str
    caption: str = ""


@dataclass(frozen=True)
class Note:
    """A paragraph; ``warning`` draws it as something that went wrong."""

    text: str
    warning: bool = False


Block = Facts | Table | Image | Gallery | Video | Note


@dataclass
class Section:
    title: str
    blocks: list[Block] = field(default_factory=list)


_STYLE = """
body { font-family: sans-serif; margin: 24px auto; max-width: 1100px; color: #222; background: #fff; }
h1 { margin-bottom: 0; } .subtitle { color: #555; margin-top: 4px; }
h2 { border-bottom: 2px solid #ccd; padding-bottom: 4px; margin-top: 32px; }
table { border-collapse: collapse; margin: 8px 0 16px; font-size: 14px; }
th, td { border: 1px solid #ccd; padding: 4px 10px; text-align: left; }
th { background: #e8ebf4; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.end td { border-bottom: 2px solid #889; }
caption { caption-side: bottom; color: #555; font-size: 13px; padding-top: 4px; text-align: left; }
dl { display: grid; grid-template-columns: max-content auto; gap: 4px 16px; }
dt { font-weight: bold; } dd { margin: 0; }
figure { margin: 8px 0 16px; } figure img, figure video { max-width: 100%; border: 1px solid #dde; }
figcaption { color: #555; font-size: 13px; }
.gallery { display: grid; grid-template-columns: repeat(auto-fill, minmax(240px, 1fr)); gap: 8px; }
.note { color: #444; } .warning { color: #a40; font-weight: bold; }
footer { margin-top: 40px; color: #888; font-size: 12px; }
"""


def png_uri(png: bytes) -> str:
    """``data:image/png;base64,...`` for PNG bytes."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _facts(block: Facts) -> str:
    rows = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in block.items)
    return f"<dl>{rows}</dl>"


def _is_number(cell: str) -> bool:
    text = cell.replace("%", "").replace(",", "").strip()
    try:
        float(text)
    except ValueError:
        return False
    return True


def _table(block: Table) -> str:
    head = "".join(f"<th>{_e(c)}</th>" for c in block.columns)
    body = []
    for i, row in enumerate(block.rows):
        end = block.group and (i + 1) % block.group == 0 and i + 1 < len(block.rows)
        cells = "".join(f'<td class="num">{_e(c)}</td>' if _is_number(c) else f"<td>{_e(c)}</td>" for c in row)
        body.append(f'<tr class="end">{cells}</tr>' if end else f"<tr>{cells}</tr>")
    caption = f"<caption>{_e(block.caption)}</caption>" if block.caption else ""
    return f"<table>{caption}<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _image(block: Image) -> str:
    caption = f"<figcaption>{_e(block.caption)}</figcaption>" if block.caption else ""
    return f'<figure><img src="{png_uri(block.png)}" alt="{_e(block.alt or block.caption)}">{caption}</figure>'


def _gallery(block: Gallery) -> str:
    return '<div class="gallery">' + "".join(_image(i) for i in block.images) + "</div>"


def _video(block: Video) -> str:
    caption = f"<figcaption>{_e(block.caption)}</figcaption>" if block.caption else ""
    return f'<figure><video controls preload="metadata" src="{_e(block.src)}"></video>{caption}</figure>'


def _note(block: Note) -> str:
    return f'<p class="{"warning" if block.warning else "note"}">{_e(block.text)}</p>'


_RENDER = {Facts: _facts, Table: _table, Image: _image, Gallery: _gallery, Video: _video, Note: _note}


def render_page(title: str, sections: list[Section], subtitle: str = "", footer: str = "") -> str:
    """The whole page (UTF-8 text): inline style, no script, no external resource."""
    parts = [f"<h1>{_e(title)}</h1>"]
    if subtitle:
        parts.append(f'<p class="subtitle">{_e(subtitle)}</p>')
    for section in sections:
        parts.append(f"<section><h2>{_e(section.title)}</h2>")
        parts.extend(_RENDER[type(block)](block) for block in section.blocks)
        parts.append("</section>")
    if footer:
        parts.append(f"<footer>{_e(footer)}</footer>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width\"><title>{_e(title)}</title>"
            f"<style>{_STYLE}</style></head>\n<body>\n" + "\n".join(parts) + "\n</body></html>\n")


def check_page_path(page: Path, force: bool) -> Path:
    """``page`` if a page may be written there, checked before any work: an ``.html`` name, in a
    folder that exists, not over a file unless ``force`` (:class:`ChoreoError`, exit 2, if not)."""
    if Path(page).suffix.lower() not in (".html", ".htm"):
        raise ChoreoError(f"{page}: the report is an HTML page; give a name ending in .html")
    return check_output_path(Path(page), force)


def check_video(video: Path) -> Path:
    """``video`` if it is a readable regular ``.mp4`` file; :class:`ChoreoError` naming the problem if not."""
    video = Path(video)
    if video.suffix.lower() != ".mp4":
        raise ChoreoError(f"{video}: the page shows an MP4 video; give a .mp4 file (choreo preview writes one)")
    check_regular_file(video, "an MP4 video")
    return video


def video_block(video: Path, page: Path, caption: str = "") -> Video:
    """A :class:`Video` of ``video`` (an MP4) for the page at ``page``: inlined when it is at most
    :data:`INLINE_VIDEO_MAX_BYTES`, else linked by its path relative to the page's folder."""
    video = check_video(video)
    if check_regular_file(video, "an MP4 video").st_size <= INLINE_VIDEO_MAX_BYTES:
        data = base64.b64encode(read_bytes(video, "an MP4 video", ChoreoError, INLINE_VIDEO_MAX_BYTES)).decode("ascii")
        return Video("data:video/mp4;base64," + data, caption or f"{video.name} (inlined)")
    relative = os.path.relpath(video.resolve(), Path(page).resolve().parent)
    note = f"{video.name}, linked as {relative}: keep it beside the page"
    return Video(Path(relative).as_posix(), f"{caption}; {note}" if caption else note)

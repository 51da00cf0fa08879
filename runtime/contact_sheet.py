"""The contact sheet of an episode: evenly spaced frames, top and tactile, contact drawn.

What ``vitac episode show`` writes. Each tile shows one frame: the top camera and the tactile
image side by side at the same height, the extracted contact point with its ellipse and major
axis drawn on the tactile image (green; the sensing-region centre as a grey cross), and a
caption with the frame index, its time [s], the completion label ``I`` when the file is
labelled (``held`` on frames without contact, where the no-contact rule carries it), and the
centre weight ``w``. A title band names the file, object, kind, sim/real,
length and outcome. Drawn with OpenCV (its Hershey fonts are ASCII only).

The sheet is for quick looks (one PNG, no viewer); to scrub a whole episode — every frame,
completion predicted vs label, TCP paths in 3D, events — ``vitac episode view`` logs it to
Rerun (:mod:`vitac.runtime.viewer.episode_log`, docs/viewer.md).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from vitac.runtime.atomic_files import write_bytes_atomic
from vitac.runtime.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    from vitac.runtime.contact import ContactExtractor
    from vitac.runtime.episode import Episode

__all__ = ["frame_indices", "draw_contact", "render_contact_sheet", "write_contact_sheet", "write_image_atomic"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_BG = (28, 28, 28)
_TEXT = (235, 235, 235)
_GREEN = (40, 230, 60)
_RED = (240, 60, 60)


def frame_indices(n_frames: int, count: int) -> np.ndarray:
    """``count`` evenly spaced frame indices of ``[0, n_frames)``, first and last included."""
    if count < 1:
        raise InputError("frames", ">= 1 frame", repr(count))
    if n_frames <= 0:
        return np.zeros(0, dtype=int)
    return np.unique(np.round(np.linspace(0, n_frames - 1, min(count, n_frames))).astype(int))


def draw_contact(tactile: np.ndarray, contact: Any, scale: float = 1.0) -> np.ndarray:
    """Draw a :class:`~vitac.runtime.contact.Contact` (or ``(u, v)``) on an RGB image copy.

    Args:
        tactile: RGB uint8 ``(H, W, 3)``, already scaled by ``scale`` from the source image.
        contact: a Contact, a ``(u, v)`` pair [px] in source pixels, or None (no contact).
        scale: display pixels per source pixel.
    """
    img = np.ascontiguousarray(tactile).copy()
    h, w = img.shape[:2]
    c = (int(round((w / scale - 1) / 2 * scale)), int(round((h / scale - 1) / 2 * scale)))
    cv2.drawMarker(img, c, (150, 150, 150), cv2.MARKER_CROSS, max(8, w // 12), 1, cv2.LINE_AA)
    if contact is None:
        cv2.putText(img, "no contact", (6, h - 8), _FONT, 0.5, _RED, 1, cv2.LINE_AA)
        return img
    if hasattr(contact, "u"):
        u, v = contact.u, contact.v
    else:
        u, v = (float(x) for x in contact)
    if not (np.isfinite(u) and np.isfinite(v)):
        cv2.putText(img, "no contact", (6, h - 8), _FONT, 0.5, _RED, 1, cv2.LINE_AA)
        return img
    p = (int(round(u * scale)), int(round(v * scale)))
    major = getattr(contact, "major_px", None)
    if major is not None and np.isfinite(major) and major > 0:
        angle = float(np.degrees(contact.angle_rad))  # from +u towards +v (down), as cv2.ellipse
        axes = (max(1, int(round(major * scale / 2))), max(1, int(round(contact.minor_px * scale / 2))))
        cv2.ellipse(img, p, axes, angle, 0, 360, _GREEN, 2, cv2.LINE_AA)
        d = np.array([np.cos(contact.angle_rad), np.sin(contact.angle_rad)]) * major * scale / 2
        cv2.line(img, (int(p[0] - d[0]), int(p[1] - d[1])), (int(p[0] + d[0]), int(p[1] + d[1])),
                 _GREEN, 1, cv2.LINE_AA)
    cv2.circle(img, p, 5, _GREEN, -1, cv2.LINE_AA)
    return img


def _fit_height(image: np.ndarray, height: int) -> tuple[np.ndarray, float]:
    scale = height / image.shape[0]
    width = max(1, int(round(image.shape[1] * scale)))
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR), scale


def _text(img: np.ndarray, text: str, org: tuple[int, int], size: float = 0.5, color=_TEXT) -> None:
    cv2.putText(img, text.encode("ascii", "replace").decode(), org, _FONT, size, color, 1, cv2.LINE_AA)


def render_contact_sheet(episode: "Episode", frames: int = 8, extractor: "ContactExtractor | None" = None,
                         tile_height: int = 240, columns: int | None = None) -> np.ndarray:
    """The contact sheet of ``episode`` as an RGB uint8 image.

    Args:
        episode: an open episode.
        frames: number of evenly spaced frames shown.
        extractor: contact extractor for the drawn point and ellipse; default
            ``ContactExtractor()``. Labelled files show their stored contact when the
            extractor finds none.
        tile_height: height of each image in a tile [px].
        columns: tiles per row; default about a 3:2 landscape sheet.
    """
    from vitac.runtime.contact import ContactExtractor

    if tile_height < 32 or (columns is not None and columns < 1):
        raise InputError("tile_height/columns", ">= 32 px and >= 1 column", f"{tile_height}, {columns}")
    extractor = extractor if extractor is not None else ContactExtractor()
    labels = episode.labels
    idx = frame_indices(len(episode), frames)
    caption_h = 26
    tiles = []
    for i in idx:
        top, _ = _fit_height(episode.image("top", int(i)), tile_height)
        raw_tac = episode.image("tactile", int(i))
        tac, scale = _fit_height(raw_tac, tile_height)
        contact = extractor.extract(raw_tac)
        if contact is None and labels is not None and np.all(np.isfinite(labels.contact_uv[i])):
            contact = labels.contact_uv[i]
        tac = draw_contact(tac, contact, scale)
        tile = np.full((tile_height + caption_h, top.shape[1] + 4 + tac.shape[1], 3), _BG, np.uint8)
        tile[:tile_height, :top.shape[1]] = top
        tile[:tile_height, top.shape[1] + 4:] = tac
        text = f"#{i}  t={episode.timestamps[i]:.2f} s"
        if labels is not None:
            text += f"  I={labels.completion[i]:.2f}{' (held)' if not labels.has_contact[i] else ''}"
            text += f"  w={labels.centre_weight[i]:.2f}"
        else:
            text += "  (unlabelled)"
        _text(tile, text, (6, tile_height + 18))
        tiles.append(tile)
    tile_w = max((t.shape[1] for t in tiles), default=2 * tile_height)
    tile_h = tile_height + caption_h
    if columns is None:
        columns = max(1, min(len(tiles), int(np.ceil(np.sqrt(len(tiles) * tile_h / tile_w * 1.5)))))
    rows = max(1, -(-len(tiles) // columns))
    pad, title_h = 8, 56
    sheet_w = max(columns * tile_w + (columns + 1) * pad, 640)
    sheet = np.full((title_h + rows * (tile_h + pad) + pad, sheet_w, 3), _BG, np.uint8)
    m = episode.meta
    outcome = episode.outcome.get("outcome", "?") if isinstance(episode.outcome, dict) else "not recorded"
    _text(sheet, f"{episode.path.name}: {m.object} ({m.object_kind}, {'sim' if m.sim else 'real'})", (pad, 22), 0.65)
    sub = f"{len(episode)} frames, {episode.duration_s:.1f} s at {m.fps:g} Hz   outcome: {outcome}"
    sub += "   labelled" if labels is not None else "   no labels (run `vitac label`)"
    _text(sheet, sub, (pad, 46), 0.5)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        y, x = title_h + r * (tile_h + pad), pad + c * (tile_w + pad)
        sheet[y:y + tile.shape[0], x:x + tile.shape[1]] = tile
    return sheet


def write_image_atomic(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB image (format from the suffix, e.g. ``.png``) via a temp file + rename."""
    path = Path(path)
    ok, buf = cv2.imencode(path.suffix or ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise InputError("out", "an image file name OpenCV can write (.png, .jpg)", str(path))
    write_bytes_atomic(path, buf.tobytes())
    return path


def write_contact_sheet(episode: "Episode", out: str | Path, **options: Any) -> Path:
    """Render :func:`render_contact_sheet` and write it atomically to ``out``; returns the path."""
    out = Path(out)
    if not out.parent.is_dir():
        raise InputError("out", "a file in an existing directory", str(out))
    return write_image_atomic(out, render_contact_sheet(episode, **options))

"""The gel's appearance estimated from the frame itself, when no reference frame is set.

:func:`estimate_gel` is step 3 of the contact pipeline without a reference (see
:mod:`vitac.runtime.contact.extractor`): the grey level the untouched gel would have under
the imprint, and the imprint's polarity (brighter or darker than the gel).
"""
from __future__ import annotations

import cv2
import numpy as np

from vitac.runtime.contact.config import ContactConfig

__all__ = ["estimate_gel"]


def estimate_gel(grey: np.ndarray, cfg: ContactConfig) -> tuple[np.ndarray, str]:
    """Gel estimate float32 (h, w) [grey levels] under the imprint's polarity, and that polarity, without a reference.

    ``"tophat"``: the grey opening (under bright imprints) or closing (over dark ones)
    with a square of side ``background_size``, computed on a 2x coarser grid after a
    small closing that removes markers (dark dots), upsampled bilinearly: illumination
    gradients and vignetting pass, imprints narrower than the square are removed. An
    opening is only right under bright imprints (a dark one spreads in it, and vice
    versa), so with ``polarity="auto"`` the polarity is decided first against a median
    of the same size, which is unbiased for both: the side with the larger
    above-threshold signal mass. ``"constant"``: the median grey level.

    Args:
        grey: uint8 grey image (h, w) at the working resolution.
        cfg: the pipeline settings (``background``, ``background_size``, ``polarity``, ``threshold``).
    """
    h, w = grey.shape
    # markers are ~1 % of the pad across: a closing ~4 % wide removes them
    m = max(3, int(round(0.04 * min(h, w))) | 1)
    despeckled = cv2.morphologyEx(grey, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_RECT, (m, m)))
    if cfg.background == "constant":
        level = float(np.median(despeckled))
        r = despeckled.astype(np.float32) - level
        polarity = cfg.polarity if cfg.polarity != "auto" else _vote(r, cfg.threshold)
        return np.full(grey.shape, level, np.float32), polarity
    hc, wc = max(1, h // 2), max(1, w // 2)
    coarse = cv2.resize(despeckled, (wc, hc), interpolation=cv2.INTER_AREA)
    polarity = cfg.polarity
    if polarity == "auto":
        # the vote on a grid 4x coarser again (a large median is costly)
        hv, wv = max(1, hc // 4), max(1, wc // 4)
        vote = cv2.resize(coarse, (wv, hv), interpolation=cv2.INTER_AREA)
        kv = max(3, int(round(cfg.background_size * min(hv, wv))) | 1)
        pv = kv // 2
        median = cv2.medianBlur(cv2.copyMakeBorder(vote, pv, pv, pv, pv, cv2.BORDER_REPLICATE), kv)
        polarity = _vote(vote.astype(np.float32) - median[pv:pv + hv, pv:pv + wv].astype(np.float32), cfg.threshold)
    k = max(3, int(round(cfg.background_size * min(hc, wc))) | 1)
    op = cv2.MORPH_OPEN if polarity == "bright" else cv2.MORPH_CLOSE
    pad = k // 2
    gel = cv2.morphologyEx(_edge_padded(coarse, pad, op), op,
                           cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))[pad:pad + hc, pad:pad + wc]
    return cv2.resize(gel, (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float32), polarity


def _vote(residual: np.ndarray, threshold: float) -> str:
    """``"bright"`` or ``"dark"``: the sign with the larger above-threshold mass of ``residual``."""
    bright = float(residual[residual > threshold].sum())
    dark = float(-residual[residual < -threshold].sum())
    return "bright" if bright >= dark else "dark"


def _edge_padded(image: np.ndarray, pad: int, op: int) -> np.ndarray:
    """``image`` padded by ``pad`` px replicating its edges after a 1-D ``op`` (open/close) of
    length ``2 * pad + 1`` along each edge.

    Replication keeps illumination gradients flat across the border (with clipped windows,
    an opening sinks where the gel brightens outwards, a closing rises where it darkens);
    the 1-D filter first removes imprints crossing the edge, which replication would
    otherwise stretch into a blob wider than the 2-D window (a band near a corner).
    """
    h, w = image.shape
    out = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    k = 2 * pad + 1
    row_k = cv2.getStructuringElement(cv2.MORPH_RECT, (k, 1))
    col_k = cv2.getStructuringElement(cv2.MORPH_RECT, (1, k))
    top = cv2.morphologyEx(image[:1], op, row_k)
    bottom = cv2.morphologyEx(image[-1:], op, row_k)
    left = cv2.morphologyEx(image[:, :1], op, col_k)
    right = cv2.morphologyEx(image[:, -1:], op, col_k)
    out[:pad, pad:pad + w] = top
    out[pad + h:, pad:pad + w] = bottom
    out[pad:pad + h, :pad] = left
    out[pad:pad + h, pad + w:] = right
    pick = min if op == cv2.MORPH_OPEN else max
    out[:pad, :pad] = pick(top[0, 0], left[0, 0])
    out[:pad, pad + w:] = pick(top[0, -1], right[0, 0])
    out[pad + h:, :pad] = pick(bottom[0, 0], left[-1, 0])
    out[pad + h:, pad + w:] = pick(bottom[0, -1], right[-1, 0])
    return out

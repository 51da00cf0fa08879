"""Tactile contact extraction and the centre weight (paper section IV-C, "Local Center Loss").

The paper localises the contact point ``p_t^tac = (u, v)`` "via classical image
processing": grayscale conversion, thresholding and Gaussian filtering give a contact mask,
whose largest contour is fitted with an ellipse (preferred) or characterised by PCA. The
centre weight of eq. 4, ``w_t = exp(-||p_t^tac - c|| / ||c||)``, turns it into the
per-sample weight of the local centre loss (eq. 5).

:class:`ContactExtractor` implements that pipeline for GelSight-type images (an illuminated
gel with colour gradients from the side LEDs, optional dark dot markers, and the object's
imprint, brighter or darker than the gel, or colour-shaded on its slopes):

1. grayscale (ITU-R BT.601 weights, ``cv2.COLOR_RGB2GRAY``) — or, with an RGB reference
   frame and ``colour=True``, the three colours kept (see 3);
2. exact 2x box downscaling (``cv2.INTER_AREA``) until the image is about
   ``working_size_px`` wide — 480 px frames are processed at 120 px, which is what makes
   the 0.5 ms budget; coordinates map back exactly (``u = f * u_w + (f - 1) / 2``);
3. the imprint signal: the change against a reference frame of the untouched gel when one
   is set (this cancels illumination gradients and markers, the way real sensors are used;
   the largest per-colour change, since a GelSight lights each colour from another side
   and a smooth indentation's shading can cancel in grey), else the grey difference to the
   gel estimated by a grey opening/closing much wider than an imprint
   (``background="tophat"``), the polarity decided per frame when set to ``"auto"``;
4. threshold of that signal (``polarity``: brighter, darker, or either), Gaussian filter of
   the mask (removes marker-sized specks and noise), a small closing (joins the shaded
   flanks of an indentation whose flat middle barely changes), contours;
5. the largest contour, if its area is at least ``min_area_fraction`` of the image, is
   fitted with an ellipse (``cv2.fitEllipse``, at least 5 points). A contour that touches
   the image border or for which the fit is degenerate is characterised by PCA of its
   region instead (centroid and principal axis): a least-squares ellipse through an
   outline clipped by the field of view is biased (up to ~9 px at 480 px measured on bands
   crossing the pad). A region that spans the image (touches two opposite sides: a cable
   or hem crossing the pad) gives the midpoint of its centre line inside the image — the
   principal axis through the centroid, clipped to the image — as the contact, its visible
   length as ``major_px`` and its mean width as ``minor_px``; the principal axis is the
   band direction to < 1.5 deg for bands up to ~1/4 of the pad wide.

"No contact" (nothing above threshold, or only specks smaller than the minimum area) is
returned as ``None``, never as a guessed point.

Measured (``vitac bench contact``; synthetic 480 px frames with truth, 200 random bands and
blobs of both polarities with markers, texture and noise): median error 0.29 px with a
reference frame (p99 0.9 px, all within 2 px), 0.34 px without (p99 1.6 px, 99.5 % within
2 px); colour-shaded (photometric) imprints need the reference frame. On the simulator's
renders the sim tests require >= 99 % within 3 px either way. Time per 480 px frame on one
core of the shared 2-core development machine under heavy load (load average ~9): 0.35-0.6
ms median without a reference, 0.2-0.5 ms with one; a 240 px working size halves the
median error for ~3x the time.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import InputError, describe_array

__all__ = ["ContactConfig", "Contact", "ContactExtractor", "centre_weight", "draw_contact"]


class ContactConfig(ConfigModel):
    """Settings of the contact pipeline.

    Lengths are fractions of the tactile image's shorter side, so one configuration serves
    a pad imaged at 480, 240 or 96 px (at 480 px: blur sigma 6 px, tophat square 200 px).

    Attributes:
        polarity: ``"bright"`` (imprint brighter than the gel), ``"dark"`` (darker) or
            ``"auto"`` (with a reference frame: either, the absolute difference; without
            one: the polarity with the larger signal, decided per frame).
        threshold: minimum imprint signal in [grey levels] (difference to the reference
            frame or to the estimated gel, at the working resolution).
        relative_threshold: optional extra threshold as a fraction of the strongest signal
            in the frame (``max(threshold, relative_threshold * peak)``); 0 disables it.
        blur_sigma: standard deviation of the Gaussian filter applied to the thresholded
            mask; specks much smaller than it (markers, noise) vanish. 0 disables it.
        min_area_fraction: smallest contact area as a fraction of the image area; smaller
            regions are "no contact".
        working_size_px: the image is halved (exact 2x box filter) while both sides stay at
            least this large [px]; 120 makes a 480 px frame cost ~0.2-0.3 ms.
        background: gel model used when no reference frame is set: ``"tophat"`` (grey
            opening/closing, which keeps smooth illumination and removes imprints narrower
            than ``background_size``) or ``"constant"`` (the median grey level).
        background_size: side of the ``"tophat"`` square; imprints must be narrower than
            about half of it to be found without a reference frame.
        colour: with an RGB reference frame, threshold the largest per-channel change rather
            than the grey change: a GelSight lights each colour from another side, so a smooth
            indentation shows as colour shading on its slopes, which can cancel in grey.
            Without a reference the grey image is used (the gel estimate is grey only).
        drift_compensation: with a reference frame, remove the median change over the pad
            first (the sensor's overall brightness drift since the reference was taken, which
            would otherwise lift the whole pad over the threshold).
        close_size: side of the morphological closing applied to the filtered mask; joins the
            two shaded flanks of an indentation whose flat middle barely changes. 0 disables it.
        min_ellipse_points: fewest contour points for an ellipse fit (at least 5).
    """

    polarity: Literal["auto", "bright", "dark"] = "auto"
    threshold: float = Field(15.0, gt=0, le=255)
    relative_threshold: float = Field(0.0, ge=0, lt=1)
    blur_sigma: float = Field(0.0125, ge=0, le=0.25)
    min_area_fraction: float = Field(0.002, gt=0, lt=1)
    working_size_px: int = Field(120, ge=8)
    background: Literal["tophat", "constant"] = "tophat"
    background_size: float = Field(0.42, gt=0, le=1)
    colour: bool = True
    drift_compensation: bool = True
    close_size: float = Field(0.06, ge=0, le=0.5)
    min_ellipse_points: int = Field(5, ge=5)


@dataclasses.dataclass(frozen=True)
class Contact:
    """One tactile contact in input-image pixels.

    Attributes:
        u, v: contact pixel [px] (``u`` column, ``v`` row, pixel centres at integers).
        angle_rad: major-axis direction w.r.t. ``+u`` (towards ``+v``), in (-pi/2, pi/2].
        major_px, minor_px: full axis lengths of the fitted (or moment-equivalent) ellipse [px].
        area_px: contact region area in [px^2].
        method: ``"ellipse"`` (``cv2.fitEllipse`` on the contour) or ``"pca"`` (region moments).
    """

    u: float
    v: float
    angle_rad: float
    major_px: float
    minor_px: float
    area_px: float
    method: str

    @property
    def uv(self) -> np.ndarray:
        """The contact pixel ``(u, v)`` as a float array [px]."""
        return np.array([self.u, self.v])


def _wrap_axis(angle: float) -> float:
    """An axis direction [rad] wrapped into (-pi/2, pi/2]."""
    a = math.fmod(angle + math.pi / 2, math.pi)
    if a <= 0:
        a += math.pi
    return a - math.pi / 2


def _check_image(name: str, image: object) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise InputError(name, "a numpy uint8 array (H, W, 3) RGB or (H, W) grey", type(image).__name__)
    if image.dtype != np.uint8:
        raise InputError(name, "dtype uint8 (H, W, 3) RGB or (H, W) grey", describe_array(image))
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise InputError(name, "shape (H, W, 3) RGB or (H, W) grey", describe_array(image))
    if image.shape[0] < 8 or image.shape[1] < 8:
        raise InputError(name, "an image at least 8 x 8 px", describe_array(image))
    return image


class ContactExtractor:
    """Tactile image -> :class:`Contact` or ``None`` (paper section IV-C).

    :meth:`extract` does not change the extractor, so one instance may serve several
    threads; :meth:`set_reference` should not race with it.

    Args:
        config: pipeline settings (defaults suit GelSight-like images).
        reference: optional frame of the untouched gel, same shape as the images to come.
    """

    def __init__(self, config: ContactConfig | None = None, reference: np.ndarray | None = None):
        self._config = (config if config is not None else ContactConfig()).model_copy()
        self._reference_shape: tuple[int, ...] | None = None
        self._reference_work: np.ndarray | None = None
        self._reference_colour: np.ndarray | None = None
        self._reference_grey_coarse: np.ndarray | None = None
        self._reference_colour_coarse: np.ndarray | None = None
        if reference is not None:
            self.set_reference(reference)

    @property
    def config(self) -> ContactConfig:
        """A copy of the settings in use (fixed at construction: cached reference data depends on them)."""
        return self._config.model_copy()

    # ---------------------------------------------------------------- reference frame
    @property
    def reference_shape(self) -> tuple[int, ...] | None:
        """Shape of the reference frame in use, or None."""
        return self._reference_shape

    def set_reference(self, image: np.ndarray) -> None:
        """Use ``image`` (the untouched gel, RGB uint8 (H, W, 3)) as the background.

        A stack of such frames ``(N, H, W, 3)`` is averaged first (a reference with less
        noise than one frame; ~10 frames are typical). Later frames must have the same
        ``(H, W, 3)`` shape.

        Raises:
            InputError: not uint8, not (H, W, 3) / (H, W) / (N, H, W, 3), or an empty stack.
        """
        if isinstance(image, np.ndarray) and image.ndim == 4:
            if image.dtype != np.uint8 or image.shape[0] == 0 or image.shape[3] != 3:
                raise InputError("reference", "uint8 (H, W, 3) or a non-empty stack (N, H, W, 3)", describe_array(image))
            image = np.rint(image.mean(axis=0, dtype=np.float32)).astype(np.uint8)
        image = _check_image("reference", image)
        work, _ = self._to_working(image)
        self._reference_work = work.astype(np.float32)
        self._reference_colour = self._halve_to_working(image)[0] if image.ndim == 3 else None
        self._reference_grey_coarse = _coarse(work)
        self._reference_colour_coarse = _coarse(self._reference_colour) if self._reference_colour is not None else None
        self._reference_shape = image.shape

    def clear_reference(self) -> None:
        """Forget the reference frame: estimate the gel from every frame again."""
        self._reference_work, self._reference_colour, self._reference_shape = None, None, None

    # ---------------------------------------------------------------- pipeline
    def _halve_to_working(self, image: np.ndarray) -> tuple[np.ndarray, int]:
        """``image`` (grey or RGB) halved with an exact 2x box filter while both sides stay >= working size."""
        f = 1
        n = self._config.working_size_px
        while image.shape[0] // 2 >= n and image.shape[1] // 2 >= n:
            h, w = image.shape[0] // 2 * 2, image.shape[1] // 2 * 2
            image = cv2.resize(image[:h, :w], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
            f *= 2
        return image, f

    def _to_working(self, image: np.ndarray) -> tuple[np.ndarray, int]:
        """Grey image at the working resolution (uint8) and the downscale factor ``f``."""
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        return self._halve_to_working(grey)

    def _uses_colour(self, image: np.ndarray) -> bool:
        return self._config.colour and image.ndim == 3 and self._reference_colour is not None

    def _background(self, grey: np.ndarray) -> tuple[np.ndarray, str]:
        """Gel estimate float32 (h, w) under the imprint's polarity, and that polarity, without a reference.

        ``"tophat"``: the grey opening (under bright imprints) or closing (over dark ones)
        with a square of side ``background_size``, computed on a 2x coarser grid after a
        small closing that removes markers (dark dots), upsampled bilinearly: illumination
        gradients and vignetting pass, imprints narrower than the square are removed. An
        opening is only right under bright imprints (a dark one spreads in it, and vice
        versa), so with ``polarity="auto"`` the polarity is decided first against a median
        of the same size, which is unbiased for both: the side with the larger
        above-threshold signal mass. ``"constant"``: the median grey level.
        """
        cfg = self._config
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

    def contact_mask(self, tactile: np.ndarray) -> tuple[np.ndarray, int]:
        """The filtered contact mask (uint8 0/255, working resolution) and the downscale factor.

        Exposed for inspection and visualisation; :meth:`extract` is the API.
        """
        tactile = _check_image("tactile", tactile)
        cfg = self._config
        if self._reference_shape is not None and tactile.shape != self._reference_shape:
            raise InputError("tactile", f"the reference frame's shape {self._reference_shape}", describe_array(tactile))
        if self._uses_colour(tactile):
            rgb, f = self._halve_to_working(tactile)
            ref = self._reference_colour
            if cfg.drift_compensation:
                offset = _median_change(rgb, self._reference_colour_coarse)
                if np.abs(offset).max() >= 1.0:
                    ref = cv2.add(ref, tuple(float(x) for x in offset) + (0.0,) * (4 - offset.size))
            if cfg.polarity == "bright":
                change = cv2.subtract(rgb, ref)
            elif cfg.polarity == "dark":
                change = cv2.subtract(ref, rgb)
            else:
                change = cv2.absdiff(rgb, ref)
            r, g, b = cv2.split(change)                      # cv2: numpy's max over axis 2 is 15x slower
            signal = cv2.max(cv2.max(r, g), b).astype(np.float32)   # the most changed colour
        elif self._reference_work is not None:
            grey, f = self._to_working(tactile)
            diff = grey.astype(np.float32) - self._reference_work
            if cfg.drift_compensation:
                diff -= float(_median_change(grey, self._reference_grey_coarse)[0])
            signal = {"bright": diff, "dark": -diff}.get(cfg.polarity)
            if signal is None:
                signal = np.abs(diff)
        else:
            grey, f = self._to_working(tactile)
            grey_f = grey.astype(np.float32)
            gel, polarity = self._background(grey)
            signal = grey_f - gel if polarity == "bright" else gel - grey_f
        thr = cfg.threshold
        if cfg.relative_threshold > 0:
            thr = max(thr, cfg.relative_threshold * float(signal.max()))
        mask = (signal > thr).view(np.uint8)
        sigma = cfg.blur_sigma * min(tactile.shape[:2]) / f
        if sigma >= 0.3:  # float32: OpenCV's bit-exact uint8 Gaussian is 4x slower
            k = 2 * int(math.ceil(3 * sigma)) + 1
            mask = cv2.GaussianBlur(mask.astype(np.float32), (k, k), sigma, borderType=cv2.BORDER_REPLICATE)
            mask = (mask > 0.5).view(np.uint8)
        c = int(round(cfg.close_size * min(tactile.shape[:2]) / f))
        if c >= 2:  # join the two shaded flanks of an indentation whose flat middle barely changes
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (c | 1, c | 1)))
        return mask * np.uint8(255), f

    def extract(self, tactile: np.ndarray) -> Contact | None:
        """The contact in ``tactile`` (RGB uint8 (H, W, 3) or grey (H, W)), or None if there is none.

        Raises:
            InputError: wrong type, dtype or shape, or a shape different from the reference frame.
        """
        mask, f = self.contact_mask(tactile)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not contours:
            return None
        areas = [cv2.contourArea(c) + 0.5 * len(c) + 1.0 for c in contours]  # ~ pixel count (Pick's theorem)
        best = int(np.argmax(areas))
        area_w = areas[best]
        h_img, w_img = tactile.shape[:2]
        if area_w * f * f < self._config.min_area_fraction * h_img * w_img:
            return None
        contour = contours[best]
        fit = self._fit(contour, mask.shape)
        cu, cv_, angle, major, minor, method = fit
        off = (f - 1) / 2.0
        return Contact(u=f * cu + off, v=f * cv_ + off, angle_rad=_wrap_axis(angle),
                       major_px=f * major, minor_px=f * minor, area_px=f * f * area_w, method=method)

    def _fit(self, contour: np.ndarray, shape: tuple[int, int]) -> tuple[float, float, float, float, float, str]:
        """Ellipse fit (preferred) or PCA of one contour, in working pixels."""
        h, w = shape
        pts = contour.reshape(-1, 2)
        clipped = bool((pts[:, 0] <= 0).any() or (pts[:, 1] <= 0).any()
                       or (pts[:, 0] >= w - 1).any() or (pts[:, 1] >= h - 1).any())
        if not clipped and len(pts) >= self._config.min_ellipse_points:
            (cu, cv_), (d1, d2), deg = cv2.fitEllipse(contour)
            x0, y0 = pts.min(axis=0)
            x1, y1 = pts.max(axis=0)
            if (cv2.contourArea(contour) > 0 and all(math.isfinite(x) for x in (cu, cv_, d1, d2, deg))
                    and min(d1, d2) > 0
                    and x0 - 0.5 <= cu <= x1 + 0.5 and y0 - 0.5 <= cv_ <= y1 + 0.5
                    and max(d1, d2) <= 2.0 * max(x1 - x0, y1 - y0) + 2.0):
                angle = math.radians(deg) if d1 >= d2 else math.radians(deg) + math.pi / 2
                # the contour runs through boundary-pixel centres: the region edge is 0.5 px further out
                return cu, cv_, angle, max(d1, d2) + 1.0, min(d1, d2) + 1.0, "ellipse"
        cu, cv_, angle, major, minor, method = self._pca(contour, pts)
        spans = (((pts[:, 0] <= 0).any() and (pts[:, 0] >= w - 1).any())
                 or ((pts[:, 1] <= 0).any() and (pts[:, 1] >= h - 1).any()))
        if spans:
            # a band across the pad: its centre line is the principal axis through the centroid;
            # the contact is that line's midpoint inside the image. This takes the position along
            # the band from the image box, not from the mask's pixel-quantised ends and edges.
            segment = _clip_line_to_box(cu, cv_, angle, w, h)
            if segment is not None:
                (u0, v0), (u1, v1) = segment
                length = math.hypot(u1 - u0, v1 - v0)
                if length > 1.0:
                    area = cv2.contourArea(contour) + 0.5 * len(pts) + 1.0
                    return (u0 + u1) / 2, (v0 + v1) / 2, angle, length, area / length, method
        return cu, cv_, angle, major, minor, method

    @staticmethod
    def _pca(contour: np.ndarray, pts: np.ndarray) -> tuple[float, float, float, float, float, str]:
        """Centroid and principal axes of the contour's region (or of its points if it has no area)."""
        m = cv2.moments(contour)
        if m["m00"] > 1e-6:
            cu, cv_ = m["m10"] / m["m00"], m["m01"] / m["m00"]
            cxx, cyy, cxy = m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
        else:  # a line or a point: PCA of the boundary pixels themselves
            p = pts.astype(np.float64)
            cu, cv_ = p.mean(axis=0)
            d = p - (cu, cv_)
            cxx, cyy, cxy = float((d[:, 0] ** 2).mean()), float((d[:, 1] ** 2).mean()), float((d[:, 0] * d[:, 1]).mean())
        angle = 0.5 * math.atan2(2 * cxy, cxx - cyy)
        tr, det = cxx + cyy, cxx * cyy - cxy * cxy
        disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
        l1, l2 = tr / 2 + disc, max(tr / 2 - disc, 0.0)
        # a uniform ellipse with full axes (A, B) has variances A^2 / 16 and B^2 / 16
        return float(cu), float(cv_), angle, 4 * math.sqrt(l1) + 1.0, 4 * math.sqrt(l2) + 1.0, "pca"


_DRIFT_GRID = 15  # cells per side of the grid the brightness drift is measured on (odd: exact median)


def _coarse(image: np.ndarray) -> np.ndarray:
    """``image`` box-averaged onto the drift grid, float32 ``(cells, C)``."""
    small = cv2.resize(image, (_DRIFT_GRID, _DRIFT_GRID), interpolation=cv2.INTER_AREA).astype(np.float32)
    return small.reshape(_DRIFT_GRID * _DRIFT_GRID, -1)


def _median_change(image: np.ndarray, reference_coarse: np.ndarray) -> np.ndarray:
    """Median per-channel change of ``image`` against the reference's :func:`_coarse` grid, ``(C,)``.

    The sensor's overall brightness drift since the reference frame (LED temperature,
    exposure); an imprint covering less than half the pad does not move it.
    """
    d = _coarse(image) - reference_coarse
    mid = d.shape[0] // 2
    return np.partition(d, mid, axis=0)[mid]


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


def _clip_line_to_box(u: float, v: float, angle: float, w: int, h: int
                      ) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """End points of the line through ``(u, v)`` at ``angle`` inside ``[-0.5, w - 0.5] x [-0.5, h - 0.5]``."""
    d = (math.cos(angle), math.sin(angle))
    t0, t1 = -math.inf, math.inf
    for p, dk, hi in ((u, d[0], w - 0.5), (v, d[1], h - 0.5)):
        if abs(dk) < 1e-12:
            if not -0.5 <= p <= hi:
                return None
            continue
        a, b = (-0.5 - p) / dk, (hi - p) / dk
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    if t0 > t1:
        return None
    return (u + t0 * d[0], v + t0 * d[1]), (u + t1 * d[0], v + t1 * d[1])


def centre_weight(contact_uv: np.ndarray, centre_uv: np.ndarray) -> np.ndarray:
    """Centre weight ``w = exp(-||p - c|| / ||c||)`` of paper eq. 4.

    The paper writes the denominator as ``c``; we read it as ``||c||`` (the distance from the
    image corner to the sensing-region centre), so a contact at the centre weighs 1 and one
    at the image corner ``exp(-1)``. A frame without contact (NaN row) gets the floor
    ``exp(-1)``: no evidence of a centred grasp, no extra weight.

    Args:
        contact_uv: contact pixels ``(..., 2)`` [px], NaN where there is no contact.
        centre_uv: sensing-region centre ``c = (u_c, v_c)`` [px], shape ``(2,)``.

    Returns:
        weights ``(...)`` in ``[exp(-1) or less, 1]`` (contacts beyond the corner distance
        weigh less than ``exp(-1)``).

    Raises:
        InputError: shapes are not ``(..., 2)`` and ``(2,)``, or the centre is zero or not finite.
    """
    p = np.asarray(contact_uv, dtype=float)
    c = np.asarray(centre_uv, dtype=float)
    if p.ndim < 1 or p.shape[-1] != 2:
        raise InputError("contact_uv", "(..., 2) contact pixels", describe_array(p))
    if c.shape != (2,):
        raise InputError("centre_uv", "(2,) sensing-region centre", describe_array(c))
    norm_c = float(np.hypot(c[0], c[1]))
    if not math.isfinite(norm_c) or norm_c <= 0:
        raise InputError("centre_uv", "a finite, non-zero centre", repr(c.tolist()))
    dist = np.hypot(p[..., 0] - c[0], p[..., 1] - c[1])
    w = np.exp(-dist / norm_c)
    return np.where(np.isnan(dist), math.exp(-1.0), w)


def draw_contact(image: np.ndarray, contact: Contact | None, colour: tuple[int, int, int] = (255, 40, 40)) -> np.ndarray:
    """A copy of ``image`` (RGB uint8) with the contact's ellipse, centre and axis drawn (for live views)."""
    image = _check_image("image", image)
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if contact is None:
        return out
    centre = (int(round(contact.u)), int(round(contact.v)))
    axes = (max(1, int(round(contact.major_px / 2))), max(1, int(round(contact.minor_px / 2))))
    thick = max(1, out.shape[1] // 240)
    cv2.ellipse(out, centre, axes, math.degrees(contact.angle_rad), 0, 360, colour, thick, cv2.LINE_AA)
    d = np.array([math.cos(contact.angle_rad), math.sin(contact.angle_rad)]) * contact.major_px / 2
    p0 = tuple(int(round(x)) for x in (contact.u - d[0], contact.v - d[1]))
    p1 = tuple(int(round(x)) for x in (contact.u + d[0], contact.v + d[1]))
    cv2.line(out, p0, p1, colour, thick, cv2.LINE_AA)
    cv2.circle(out, centre, 2 * thick + 1, colour, -1, cv2.LINE_AA)
    return out

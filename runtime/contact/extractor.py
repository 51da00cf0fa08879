"""ContactExtractor: tactile image -> contact point and ellipse (paper section IV-C).

The paper localises the contact point ``p_t^tac = (u, v)`` "via classical image
processing": grayscale conversion, thresholding and Gaussian filtering give a contact mask,
whose largest contour is fitted with an ellipse (preferred) or characterised by PCA.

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

**With a sensor calibration** (:meth:`ContactExtractor.set_calibration`, a real sensor;
:mod:`vitac.runtime.contact.calibration`): step 3 compares against the reference corrected
for the drift since it was taken, per pixel (a low-frequency gain and offset,
:func:`~vitac.runtime.contact.drift.gain_offset`), only inside the calibrated gel region;
step 4's threshold is per pixel from the measured noise (``max(threshold_floor, noise_k *
noise)``); step 5 merges the pieces of one elongated imprint and reports every contact with
a confidence (:mod:`vitac.runtime.contact.regions`; :meth:`ContactExtractor.extract_all`).
:meth:`ContactExtractor.extract_with_free_end` also reports the object's free end when it
is inside the pad (:mod:`vitac.runtime.contact.free_end`), from the same mask.
A refreshed reference (:meth:`set_reference`, at every grasp) keeps the sensor's noise and
region. With ``require_reference`` (a real sensor) and no reference the extractor raises
:class:`ReferenceMissing` instead of estimating the gel from the frame: on a real sensor that
estimate reports the LED hotspot as a contact. With ``drift_refit_frames > 1`` (a sensor
stream: the drift changes over seconds) the drift fit is reused for that many frames, so a
calibrated extractor keeps a little state between frames: use one per sensor stream.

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

import math

import cv2
import numpy as np

from vitac.runtime.contact.background import estimate_gel
from vitac.runtime.contact.config import ContactConfig
from vitac.runtime.contact.contact import Contact
from vitac.runtime.contact.calibration import SensorCalibration, smooth_signal
from vitac.runtime.contact.drift import GainOffsetDrift, coarse_grid, median_change
from vitac.runtime.contact.free_end import FreeEnd, find_free_end
from vitac.runtime.contact.image_input import check_image
from vitac.runtime.contact.regions import find_regions
from vitac.runtime.contact.shape_fit import fit_contour
from vitac.runtime.errors import InputError, VitacError, describe_array

__all__ = ["ContactExtractor", "ReferenceMissing"]


class ReferenceMissing(VitacError):
    """A real sensor's frame without a reference: no contact can be told from the gel (calibrate, or grasp
    with the pre-trace, which takes the reference)."""


class ContactExtractor:
    """Tactile image -> :class:`Contact` or ``None`` (paper section IV-C).

    Without a calibration :meth:`extract` does not change the extractor, so one instance may
    serve several threads; with one it caches the drift fit between frames (one extractor per
    sensor stream). :meth:`set_reference` should not race with it.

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
        self.calibration: SensorCalibration | None = None
        self._drift: GainOffsetDrift | None = None
        self._threshold_map: np.ndarray | None = None
        self._valid: np.ndarray | None = None
        if reference is not None:
            self.set_reference(reference)

    def set_calibration(self, calibration: SensorCalibration) -> None:
        """Use a sensor calibration: its reference, per-pixel noise threshold and gel region (module docstring).

        Raises:
            InputError: the calibration was made at another working resolution than this extractor's.
        """
        cfg = self._config
        if calibration.working_size_px != cfg.working_size_px:
            raise InputError("calibration.working_size_px", f"{cfg.working_size_px} (the extractor's)",
                             repr(calibration.working_size_px))
        self.set_reference(calibration.reference)
        if calibration.noise.shape != self._reference_work.shape:
            raise InputError("calibration.noise", f"shape {self._reference_work.shape}", repr(calibration.noise.shape))
        self.calibration = calibration
        self._threshold_map = np.maximum(cfg.threshold_floor, cfg.noise_k * calibration.noise).astype(np.float32)
        self._drift_threshold = 2.0 * float(np.median(self._threshold_map))
        self._valid = calibration.valid > 0
        self._valid_f = self._valid.astype(np.float32)
        self._drift = None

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
        image = check_image("reference", image)
        work, _ = self._to_working(image)
        self._reference_work = work.astype(np.float32)
        self._reference_colour = self._halve_to_working(image)[0] if image.ndim == 3 else None
        self._reference_colour_f = None if self._reference_colour is None else self._reference_colour.astype(np.float32)
        self._drift = None  # the drift model caches the reference: rebuilt on the next calibrated frame
        self._reference_grey_coarse = coarse_grid(work)
        self._reference_colour_coarse = coarse_grid(self._reference_colour) if self._reference_colour is not None else None
        self._reference_shape = image.shape

    def clear_reference(self) -> None:
        """Forget the reference frame (and a calibration): estimate the gel from every frame again."""
        self._reference_work, self._reference_colour, self._reference_shape = None, None, None
        self.calibration, self._threshold_map, self._valid = None, None, None

    @property
    def has_reference(self) -> bool:
        return self._reference_work is not None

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

    def contact_mask(self, tactile: np.ndarray) -> tuple[np.ndarray, int]:
        """The filtered contact mask (uint8 0/255, working resolution) and the downscale factor.

        Exposed for inspection and visualisation; :meth:`extract` is the API.
        """
        mask, f, _, _ = self._mask_and_signal(tactile)
        return mask, f

    def _calibrated_signal(self, tactile: np.ndarray) -> tuple[np.ndarray, int]:
        """The imprint signal against the drift-corrected reference, zero outside the gel region."""
        cfg = self._config
        if tactile.ndim == 3:
            frame, f = self._halve_to_working(tactile)
            ref = self._reference_colour_f
        else:
            frame, f = self._to_working(tactile)
            ref = self._reference_work.reshape(frame.shape[0], frame.shape[1], 1)
        frame = frame.astype(np.float32).reshape(ref.shape)
        if self._drift is None or self._drift.shape != ref.shape:
            self._drift = GainOffsetDrift(ref, self._valid, self._drift_threshold)
            self._corrected, self._since_fit = None, 0
        corrected = self._corrected
        if corrected is None or self._since_fit >= cfg.drift_refit_frames:
            # the drift is slow (LED warm-up, exposure): refit every few frames, not every frame
            a, b = self._drift.fit(frame)
            corrected = cv2.add(cv2.multiply(np.ascontiguousarray(a), ref), np.ascontiguousarray(b))
            self._corrected, self._since_fit = corrected, 0
        self._since_fit += 1
        if cfg.polarity == "bright":
            diff = cv2.subtract(frame, corrected)
        elif cfg.polarity == "dark":
            diff = cv2.subtract(corrected, frame)
        else:
            diff = cv2.absdiff(frame, corrected)
        channels = cv2.split(diff)                              # cv2: numpy's max over an axis is ~15x slower
        signal = channels[0]
        for ch in channels[1:]:
            signal = cv2.max(signal, ch)
        signal = cv2.multiply(smooth_signal(signal), self._valid_f)
        return signal, f

    def _mask_and_signal(self, tactile: np.ndarray):
        """(mask uint8 0/255, factor, signal float32, threshold scalar or map) at the working resolution."""
        tactile = check_image("tactile", tactile)
        cfg = self._config
        if self._reference_shape is not None and tactile.shape != self._reference_shape:
            raise InputError("tactile", f"the reference frame's shape {self._reference_shape}", describe_array(tactile))
        if self._reference_work is None and cfg.require_reference:
            raise ReferenceMissing("tactile frame of a real sensor without a reference: calibrate the sensor "
                                   "(vitac tactile calibrate) or take one with the gripper open (the pre-trace)")
        if self.calibration is not None:
            signal, f = self._calibrated_signal(tactile)
            thr = self._threshold_map
            if cfg.calibrated_relative_threshold > 0:  # the imprint's core, not the gel's bulge around it
                thr = np.maximum(thr, cfg.calibrated_relative_threshold * float(signal.max()))
            mask = (signal > thr).view(np.uint8)
            c = int(round(cfg.close_size * min(tactile.shape[:2]) / f))
            if c >= 2:  # the signal was smoothed instead of the mask: only the closing remains
                mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE,
                                        cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (c | 1, c | 1)))
            return mask * np.uint8(255), f, signal, thr
        if self._uses_colour(tactile):
            rgb, f = self._halve_to_working(tactile)
            ref = self._reference_colour
            if cfg.drift_compensation:
                offset = median_change(rgb, self._reference_colour_coarse)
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
                diff -= float(median_change(grey, self._reference_grey_coarse)[0])
            signal = {"bright": diff, "dark": -diff}.get(cfg.polarity)
            if signal is None:
                signal = np.abs(diff)
        else:
            grey, f = self._to_working(tactile)
            grey_f = grey.astype(np.float32)
            gel, polarity = estimate_gel(grey, cfg)
            signal = grey_f - gel if polarity == "bright" else gel - grey_f
        thr = cfg.threshold
        if cfg.relative_threshold > 0:
            thr = max(thr, cfg.relative_threshold * float(signal.max()))
        mask = (signal > thr).view(np.uint8)
        return self._filter_mask(mask, tactile, f), f, signal, thr

    def _filter_mask(self, mask: np.ndarray, tactile: np.ndarray, f: int) -> np.ndarray:
        """Gaussian filter and closing of a thresholded mask (0/1) -> uint8 0/255."""
        cfg = self._config
        sigma = cfg.blur_sigma * min(tactile.shape[:2]) / f
        if sigma >= 0.3:  # float32: OpenCV's bit-exact uint8 Gaussian is 4x slower
            k = 2 * int(math.ceil(3 * sigma)) + 1
            mask = cv2.GaussianBlur(mask.astype(np.float32), (k, k), sigma, borderType=cv2.BORDER_REPLICATE)
            mask = (mask > 0.5).view(np.uint8)
        c = int(round(cfg.close_size * min(tactile.shape[:2]) / f))
        if c >= 2:  # join the two shaded flanks of an indentation whose flat middle barely changes
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (c | 1, c | 1)))
        return mask * np.uint8(255)

    def extract(self, tactile: np.ndarray) -> Contact | None:
        """The contact in ``tactile`` (RGB uint8 (H, W, 3) or grey (H, W)), or None if there is none.

        Raises:
            InputError: wrong type, dtype or shape, or a shape different from the reference frame.
            ReferenceMissing: ``require_reference`` and no reference.
        """
        if self.calibration is not None:
            found = self.extract_all(tactile)
            return found[0] if found else None
        mask, f = self.contact_mask(tactile)
        return self._largest_contact(mask, f, tactile.shape[:2])

    def extract_with_free_end(self, tactile: np.ndarray) -> tuple[Contact | None, FreeEnd | None]:
        """The contact and the object's free end seen in ``tactile`` (:mod:`~vitac.runtime.contact.free_end`),
        from one contact mask (with a calibration the contact's own pipeline runs as in :meth:`extract`).

        Raises:
            as :meth:`extract`.
        """
        mask, f, signal, thr = self._mask_and_signal(tactile)
        if self.calibration is not None:
            found = self._region_contacts(mask, f, signal, thr, tactile.shape[:2])
            contact = found[0] if found else None
        else:
            contact = self._largest_contact(mask, f, tactile.shape[:2])
        return contact, find_free_end(mask, f, image_width_px=tactile.shape[1])

    def _largest_contact(self, mask: np.ndarray, f: int, image_shape: tuple[int, ...]) -> Contact | None:
        """The largest contour of the mask as a :class:`Contact` (None: nothing above the minimum area)."""
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not contours:
            return None
        areas = [cv2.contourArea(c) + 0.5 * len(c) + 1.0 for c in contours]  # ~ pixel count (Pick's theorem)
        best = int(np.argmax(areas))
        area_w = areas[best]
        h_img, w_img = image_shape[:2]
        if area_w * f * f < self._config.min_area_fraction * h_img * w_img:
            return None
        contour = contours[best]
        fit = fit_contour(contour, mask.shape, self._config.min_ellipse_points)
        cu, cv_, angle, major, minor, method = fit
        off = (f - 1) / 2.0
        return Contact(u=f * cu + off, v=f * cv_ + off, angle_rad=_wrap_axis(angle),
                       major_px=f * major, minor_px=f * minor, area_px=f * f * area_w, method=method,
                       n_contacts=sum(1 for a in areas if a * f * f >= self._config.min_area_fraction * h_img * w_img))

    def extract_all(self, tactile: np.ndarray) -> list[Contact]:
        """Every contact in ``tactile``, largest first (pieces of one elongated imprint merged; with a
        calibration, :mod:`vitac.runtime.contact.regions`; without one, the regions of the mask)."""
        mask, f, signal, thr = self._mask_and_signal(tactile)
        return self._region_contacts(mask, f, signal, thr, tactile.shape[:2])

    def _region_contacts(self, mask: np.ndarray, f: int, signal: np.ndarray, thr, image_shape: tuple[int, ...]
                         ) -> list[Contact]:
        cfg = self._config
        h_img, w_img = image_shape[:2]
        regions = find_regions(mask, signal, thr, cfg.min_area_fraction * h_img * w_img / (f * f),
                               math.radians(cfg.merge_angle_deg), cfg.merge_distance * min(h_img, w_img) / f,
                               cfg.min_ellipse_points)
        if self.calibration is not None:
            regions = [r for r in regions if r.confidence >= cfg.min_confidence]
        off = (f - 1) / 2.0
        return [Contact(u=f * r.u + off, v=f * r.v + off, angle_rad=_wrap_axis(r.angle), major_px=f * r.major,
                        minor_px=f * r.minor, area_px=f * f * r.area, method=r.method, confidence=r.confidence,
                        n_contacts=len(regions), pieces=r.pieces) for r in regions]


def _wrap_axis(angle: float) -> float:
    """An axis direction [rad] wrapped into (-pi/2, pi/2]."""
    a = math.fmod(angle + math.pi / 2, math.pi)
    if a <= 0:
        a += math.pi
    return a - math.pi / 2

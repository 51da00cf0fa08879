"""The contact pipeline's settings: :class:`ContactConfig` (validated at construction)."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from vitac.runtime.config import ConfigModel

__all__ = ["ContactConfig"]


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
        require_reference: a real sensor: without a reference frame (or calibration) the
            extractor refuses (:class:`~vitac.runtime.contact.extractor.ReferenceMissing`)
            instead of estimating the gel from the frame, which on a real sensor reports the
            LED hotspot as a contact. The simulator keeps the estimate (False).
        noise_k: with a sensor calibration, the per-pixel threshold is
            ``max(threshold_floor, noise_k * noise)``, ``noise`` the level the sensor's noise
            reaches about once in 10^4 pixel-frames (:mod:`~vitac.runtime.contact.calibration`) [-].
        threshold_floor: the lowest per-pixel threshold with a calibration [grey levels].
        merge_angle_deg: pieces of one elongated imprint are merged when their axes agree
            within this angle and each lies on the other's axis line [deg].
        merge_distance: ... and within this distance across the line (fraction of the image side).
        calibrated_relative_threshold: with a calibration, the threshold is also at least this
            fraction of the frame's strongest signal: a firm press bulges the gel around the
            imprint, and the faint halo would pull the centre off the imprint; 0 disables it.
        drift_refit_frames: with a calibration, the drift's gain and offset are refitted every
            this many frames and reused in between (1 = every frame, for independent frames; a
            sensor stream uses 8, 0.27 s at 30 Hz: the drift changes over seconds) [-].
        min_confidence: with a calibration, contacts of lower confidence are not reported (a
            region barely over the threshold is more likely a drift residue than an imprint).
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
    require_reference: bool = False
    noise_k: float = Field(1.25, gt=0, le=50)
    threshold_floor: float = Field(4.0, gt=0, le=255)
    merge_angle_deg: float = Field(15.0, ge=0, le=90)
    merge_distance: float = Field(0.04, ge=0, le=0.5)
    calibrated_relative_threshold: float = Field(0.25, ge=0, lt=1)
    min_confidence: float = Field(0.05, ge=0, lt=1)
    drift_refit_frames: int = Field(1, ge=1, le=300)

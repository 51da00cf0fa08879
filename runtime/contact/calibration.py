"""Per-sensor calibration of a real tactile sensor, from frames without contact.

A real GelSight-type sensor differs from the simulator's in four ways the contact pipeline
must know about (issue "tactile contact on real sensors"): its untouched-gel image (LED
hotspots, colour gradients, markers), its pixel noise (larger at the dark border), the part
of the image that is gel at all (the housing and the dark border are not), and its identity.
:class:`SensorCalibration` holds them, measured from ``N >= 2`` no-contact frames:

- ``reference``: the mean frame (RGB uint8): the background every change is measured against;
- ``noise``: per pixel, at the extractor's working resolution, the level the noise of the
  signal the extractor thresholds (the largest per-colour change against the mean, smoothed
  by a Gaussian of ``SIGNAL_SIGMA_PX``) reaches: its mean plus four standard deviations over
  the frames, exceeded by noise about once in 10^4 pixel-frames [grey levels]; the
  extractor's threshold becomes ``max(threshold_floor, noise_k * noise)`` per pixel, so a
  quiet centre detects a soft cloth that changes it by ~10 grey levels while the noisy
  border does not fire;
- ``valid``: the gel region (working resolution, uint8 0/255): pixels whose reference
  brightness is at least ``border_fraction`` of the pad's median, the largest connected
  region, holes (markers) filled, eroded by ``erode_fraction`` of the image side so that the
  darker, noisier rim is left out; changes outside it never become contacts;
- ``sensor_id`` and the image shape; the file says when and from how many frames.

Stored as one ``.npz`` (written atomically) with a JSON header.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import json
from pathlib import Path

import cv2
import numpy as np

from vitac.runtime.atomic_files import atomic_output
from vitac.runtime.errors import ConfigError, InputError, describe_array

__all__ = ["SensorCalibration", "CALIBRATION_SCHEMA", "SIGNAL_SIGMA_PX", "smooth_signal"]

CALIBRATION_SCHEMA = "vitac-tactile-calibration/1"
#: the calibrated signal's Gaussian smoothing at the working resolution [px]: noise down ~2.5x,
#: a 2 px wire keeps ~60 % of its peak (the mask is not blurred afterwards, so thin lines survive)
SIGNAL_SIGMA_PX = 1.0


def smooth_signal(signal: np.ndarray) -> np.ndarray:
    """The calibrated imprint signal smoothed by :data:`SIGNAL_SIGMA_PX` (float32, same shape)."""
    return cv2.GaussianBlur(signal.astype(np.float32), (5, 5), SIGNAL_SIGMA_PX, borderType=cv2.BORDER_REPLICATE)


def halve_to(image: np.ndarray, working_size_px: int) -> tuple[np.ndarray, int]:
    """``image`` halved with an exact 2x box filter while both sides stay >= ``working_size_px``; the factor."""
    f = 1
    while image.shape[0] // 2 >= working_size_px and image.shape[1] // 2 >= working_size_px:
        h, w = image.shape[0] // 2 * 2, image.shape[1] // 2 * 2
        image = cv2.resize(image[:h, :w], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        f *= 2
    return image, f


@dataclasses.dataclass(frozen=True)
class SensorCalibration:
    """One sensor's calibration (module docstring).

    Attributes:
        sensor_id: the sensor's identity (serial number, or a name).
        reference: (H, W, 3) uint8 mean no-contact frame.
        noise: (h, w) float32 per-pixel noise at the working resolution [grey levels].
        valid: (h, w) uint8 0/255 gel region at the working resolution.
        working_size_px: the working resolution the maps are at.
        frames: how many frames it was made from.
        created: ISO time of the calibration.
    """

    sensor_id: str
    reference: np.ndarray
    noise: np.ndarray
    valid: np.ndarray
    working_size_px: int
    frames: int
    created: str

    @classmethod
    def from_frames(cls, frames: np.ndarray, sensor_id: str, working_size_px: int = 120,
                    border_fraction: float = 0.45, erode_fraction: float = 0.02) -> "SensorCalibration":
        """Calibrate from ``frames`` (N, H, W, 3) uint8 without contact (20-30 are typical).

        With one frame the noise cannot be measured over time: it is estimated from the frame
        (the per-colour MAD of the frame minus its 3x3 mean, ``sigma = 1.4826 MAD / 0.943``;
        the thresholded statistic reaches about ``2 sigma``), one level for the whole pad.

        Raises:
            InputError: not a uint8 stack of RGB frames.
        """
        frames = np.asarray(frames)
        if frames.ndim == 3:
            frames = frames[None]
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[0] < 1 or frames.shape[3] != 3:
            raise InputError("frames", "uint8 (N, H, W, 3) no-contact frames", describe_array(frames))
        reference = np.rint(frames.mean(axis=0, dtype=np.float32)).astype(np.uint8)
        ref_w, _ = halve_to(reference, working_size_px)
        if frames.shape[0] == 1:
            x = ref_w.astype(np.float32)
            r = x - cv2.blur(x, (3, 3))
            sigma = max(1.4826 * float(np.median(np.abs(r[..., c] - np.median(r[..., c])))) / 0.943
                        for c in range(3))
            noise = np.full(ref_w.shape[:2], 2.0 * max(sigma, 0.5), np.float32)
        else:
            changes = []
            for frame in frames:
                w, _ = halve_to(frame, working_size_px)
                d = cv2.absdiff(w, ref_w)
                changes.append(smooth_signal(np.max(d, axis=2)))
            stack = np.stack(changes)
            noise = (stack.mean(axis=0) + 4.0 * stack.std(axis=0)).astype(np.float32)
            noise = cv2.GaussianBlur(noise, (7, 7), 2.0)  # a per-pixel estimate from N frames is noisy itself
        grey = cv2.cvtColor(ref_w, cv2.COLOR_RGB2GRAY)
        bright = (grey >= border_fraction * float(np.median(grey))).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(bright, 8)
        if n > 1:
            keep = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            bright = (labels == keep).astype(np.uint8)
        contours, _ = cv2.findContours(bright, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        valid = np.zeros_like(bright)
        cv2.drawContours(valid, contours, -1, 1, thickness=cv2.FILLED)  # markers and dark specks: inside
        e = max(1, int(round(erode_fraction * min(grey.shape))))
        valid = cv2.erode(valid, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * e + 1, 2 * e + 1)))
        created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        return cls(str(sensor_id), reference, noise, valid * np.uint8(255), int(working_size_px),
                   int(frames.shape[0]), created)

    @property
    def image_shape(self) -> tuple[int, ...]:
        return tuple(self.reference.shape)

    @property
    def valid_fraction(self) -> float:
        return float(np.mean(self.valid > 0))

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (``.npz``) atomically; returns it."""
        path = Path(path)
        header = {"schema": CALIBRATION_SCHEMA, "sensor_id": self.sensor_id, "working_size_px": self.working_size_px,
                  "frames": self.frames, "created": self.created, "image_shape": list(self.image_shape)}
        with atomic_output(path) as f:
            np.savez_compressed(f, header=np.frombuffer(json.dumps(header).encode(), np.uint8),
                                reference=self.reference, noise=self.noise, valid=self.valid)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "SensorCalibration":
        """Read a calibration file.

        Raises:
            ConfigError: not a readable calibration of this schema (the file named).
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                header = json.loads(bytes(z["header"]).decode())
                ref, noise, valid = z["reference"], z["noise"], z["valid"]
        except (OSError, ValueError, KeyError) as exc:
            raise ConfigError("tactile_calibration", str(path), f"a tactile calibration file ({exc})", path) from None
        if header.get("schema") != CALIBRATION_SCHEMA:
            raise ConfigError("tactile_calibration", header.get("schema"), f"schema {CALIBRATION_SCHEMA!r}", path)
        if ref.dtype != np.uint8 or ref.ndim != 3 or noise.shape != valid.shape:
            raise ConfigError("tactile_calibration", str(path), "reference uint8 (H, W, 3), noise and valid alike",
                              path)
        return cls(header["sensor_id"], ref, noise.astype(np.float32), valid.astype(np.uint8),
                   int(header["working_size_px"]), int(header["frames"]), str(header["created"]))

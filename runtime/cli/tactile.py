"""``vitac tactile calibrate|check``: calibrate a real tactile sensor from frames without contact, and try it.

``vitac tactile calibrate --out mini.npz --sensor-id GSMINI-1234 --device /dev/video2 [--frames 30]``
captures no-contact frames (nothing touching the gel) from a camera device; ``--images DIR``
takes them from image files, ``--episode FILE`` from the frames of an episode that have no
contact (its labels, else its recorded contact pixels). The file holds the reference frame,
per-pixel noise, the gel region and the sensor's identity
(:class:`~vitac.runtime.contact.calibration.SensorCalibration`); put its path in
``robot.cameras.tactile.calibration`` of ``robot.yaml``.

``vitac tactile check --calibration mini.npz --images DIR`` prints the contacts found in each
image with the calibration (and ``--device`` a few live frames).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    cal = sub.add_parser("calibrate", help="calibrate from no-contact frames (device, image files or an episode)")
    src = cal.add_mutually_exclusive_group(required=True)
    src.add_argument("--device", help="camera device index, path or GStreamer pipeline")
    src.add_argument("--images", type=Path, help="directory of no-contact image files (PNG/JPEG)")
    src.add_argument("--episode", type=Path, help="episode file: its frames without contact")
    cal.add_argument("--out", type=Path, required=True, help="calibration file to write (.npz)")
    cal.add_argument("--sensor-id", required=True, help="the sensor's identity (serial number)")
    cal.add_argument("--frames", type=int, default=30, help="frames to capture from --device (default 30)")
    cal.add_argument("--width", type=int, default=None, help="--device frame width [px]")
    cal.add_argument("--height", type=int, default=None, help="--device frame height [px]")
    cal.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    chk = sub.add_parser("check", help="contacts found with a calibration")
    chk.add_argument("--calibration", type=Path, required=True)
    src = chk.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", type=Path, help="directory of image files")
    src.add_argument("--device", help="camera device: check 10 live frames")
    chk.add_argument("--json", action="store_true")


def _read_images(directory: Path) -> tuple[list[str], np.ndarray]:
    import cv2

    from vitac.runtime.errors import InputError

    files = sorted(p for p in directory.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp"))
    if not files:
        raise InputError("--images", "a directory with PNG/JPEG files", f"none in {directory}")
    images = []
    for p in files:
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError("--images", "readable image files", f"{p} does not decode")
        images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    shapes = {im.shape for im in images}
    if len(shapes) != 1:
        raise InputError("--images", "images of one size", f"sizes {sorted(shapes)}")
    return [p.name for p in files], np.stack(images)


def _device_frames(source: str, n: int, width: int | None, height: int | None) -> np.ndarray:
    from vitac.runtime.capture import OpenCVCamera

    cam = OpenCVCamera(source, name="tactile", width=width, height=height)
    cam.start()
    try:
        for _ in range(5):  # auto exposure settles
            cam.read()
        frames = []
        for _ in range(n):
            frames.append(cam.read().image)
            time.sleep(0.02)
        return np.stack(frames)
    finally:
        cam.stop()


def _episode_frames(path: Path) -> np.ndarray:
    from vitac.runtime.episode import Episode
    from vitac.runtime.errors import InputError

    with Episode.open(path) as ep:
        if ep.labels is not None:
            uv = np.asarray(ep.labels.contact_uv, float)
        else:
            uv = np.asarray((ep.predictions or {}).get("contact_uv_px", np.zeros((len(ep), 2))), float)
        idx = np.flatnonzero(~np.all(np.isfinite(uv), axis=1))
        if idx.size < 2:
            raise InputError("--episode", "an episode with at least 2 frames without contact",
                             f"{idx.size} in {path}")
        return np.stack([ep.image("tactile", int(i)) for i in idx[:60]])


def run(args: argparse.Namespace) -> int:
    from vitac.runtime.contact import ContactConfig, ContactExtractor
    from vitac.runtime.contact.calibration import SensorCalibration

    if args.action == "calibrate":
        if args.images is not None:
            _, frames = _read_images(args.images)
        elif args.episode is not None:
            frames = _episode_frames(args.episode)
        else:
            frames = _device_frames(args.device, args.frames, args.width, args.height)
        cal = SensorCalibration.from_frames(frames, args.sensor_id)
        cal.save(args.out)
        doc = {"out": str(args.out), "sensor_id": cal.sensor_id, "frames": cal.frames,
               "image_shape": list(cal.image_shape), "valid_fraction": cal.valid_fraction,
               "noise_median": float(np.median(cal.noise)), "noise_p99": float(np.percentile(cal.noise, 99))}
        print(json.dumps(doc) if args.json else
              f"{args.out}: sensor {cal.sensor_id}, {cal.frames} frames {cal.image_shape[1]}x{cal.image_shape[0]}, "
              f"gel region {cal.valid_fraction:.0%} of the image, noise level median {doc['noise_median']:.1f} "
              f"(p99 {doc['noise_p99']:.1f}) grey levels")
        return 0
    cal = SensorCalibration.load(args.calibration)
    ex = ContactExtractor(ContactConfig(require_reference=True))
    ex.set_calibration(cal)
    if args.images is not None:
        names, frames = _read_images(args.images)
    else:
        frames = _device_frames(args.device, 10, cal.image_shape[1], cal.image_shape[0])
        names = [f"frame {i}" for i in range(len(frames))]
    rows = []
    for name, frame in zip(names, frames):
        found = ex.extract_all(frame)
        rows.append({"image": name, "contacts": [{"u": c.u, "v": c.v, "angle_deg": float(np.degrees(c.angle_rad)),
                                                  "confidence": c.confidence, "pieces": c.pieces} for c in found]})
    if args.json:
        print(json.dumps({"calibration": str(args.calibration), "images": rows}))
    else:
        for r in rows:
            cs = ", ".join(f"({c['u']:.0f}, {c['v']:.0f}) {c['angle_deg']:.0f} deg conf {c['confidence']:.2f}"
                           for c in r["contacts"]) or "no contact"
            print(f"{r['image']}: {cs}", file=sys.stdout)
    return 0

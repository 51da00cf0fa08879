"""``vitac bench contact``: tactile contact extraction time per frame, its accuracy, and the codec study.

Timing: :meth:`ContactExtractor.extract` on synthetic GelSight-like frames
(:mod:`vitac.runtime.benches.synthetic_tactile`: random bands and blobs, both polarities,
markers, texture, noise; 32 distinct frames cycled, 8 with ``--quick``) at 480 x 480 without a reference frame
(the default, illumination estimated per frame) and with one, and at 240 and 96 px.
OpenCV runs single-threaded (``cv2.setNumThreads(1)``, restored afterwards): the figure is
per core, as on a robot computer that runs other work beside it. Target: 0.5 ms median at
480 px.

Baseline, measured in this run: the paper's pipeline taken literally (grayscale, fixed
threshold, Gaussian filter, contours, largest contour, ``cv2.fitEllipse``) at full 480 px
resolution, single-threaded, on the same frames with the same reference-frame subtraction
available to it; ``speedup_480`` is its median over ours (unit ``x``).

``extract_480_cpu`` is the same call timed by the thread's CPU clock instead of the wall
clock: on a shared, overloaded machine it leaves out the time the process was descheduled
(cache interference remains), so it is closer to what a quiet core gives.

Accuracy: contact error [px] against the generator's truth on fresh random frames, without
and with a reference frame (median, p99, and the fraction within 2 px); unless ``--quick``
also at a 240 px working size (2x instead of 4x downscaling) with its time, which is what
the default 120 px working size gives up for its speed (measured: ~0.15 px of median
error for 3x less time). Unless ``--quick``,
the tactile rows of the codec study (:mod:`vitac.runtime.benches.codecs`, synthetic frames
only here) follow: kB per frame and contact shift after lossy coding.
"""
from __future__ import annotations

import math
import sys
import time

import cv2
import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise, time_calls
from vitac.runtime.benches.synthetic_tactile import random_scene, render_reference, render_tactile
from vitac.runtime.contact import ContactConfig, ContactExtractor

__all__ = ["run", "paper_pipeline_full_resolution"]


def paper_pipeline_full_resolution(tactile: np.ndarray, reference: np.ndarray | None = None,
                                   threshold: float = 15.0, sigma_px: float = 6.0) -> tuple[float, float] | None:
    """The baseline: paper IV-C's steps at full resolution, no downscaling, ``(u, v)`` or None."""
    grey = cv2.cvtColor(tactile, cv2.COLOR_RGB2GRAY)
    if reference is not None:
        grey = cv2.absdiff(grey, cv2.cvtColor(reference, cv2.COLOR_RGB2GRAY))
    _, mask = cv2.threshold(grey, threshold, 255, cv2.THRESH_BINARY)
    k = 2 * int(math.ceil(3 * sigma_px)) + 1
    mask = cv2.GaussianBlur(mask, (k, k), sigma_px)
    _, mask = cv2.threshold(mask, 127, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea)
    if len(c) < 5:
        return None
    (u, v), _, _ = cv2.fitEllipse(c)
    return u, v


def _thread_time_calls(fn, repeats: int, warmup: int) -> list[float]:
    """CPU time of this thread per call of ``fn`` in [ms] (excludes time descheduled by other load)."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.thread_time_ns()
        fn()
        out.append((time.thread_time_ns() - t0) * 1e-6)
    return out


def _frames(n: int, size: int, seed: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    imgs, refs = [], []
    for _ in range(n):
        scene = random_scene(rng, 480)
        img, _ = render_tactile(scene)
        ref = render_reference(scene)
        if size != 480:
            img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
            ref = cv2.resize(ref, (size, size), interpolation=cv2.INTER_AREA)
        imgs.append(img)
        refs.append(ref)
    return imgs, refs


def _cycled(fn, frames: list) -> callable:
    state = {"i": 0}

    def call():
        k = state["i"] % len(frames)
        state["i"] += 1
        return fn(k)
    return call


def _accuracy(n: int, seed: int, finer: bool) -> list[dict]:
    rng = np.random.default_rng(seed)
    errs: dict[str, list[float]] = {"no_reference": [], "reference": []}
    fine = ContactConfig(working_size_px=240)
    if finer:
        errs.update({"no_reference_working240": [], "reference_working240": []})
    for _ in range(n):
        scene = random_scene(rng, 480)
        img, truth = render_tactile(scene)
        ref = render_reference(scene)
        extractors = [("no_reference", ContactExtractor()), ("reference", ContactExtractor(reference=ref))]
        if finer:
            extractors += [("no_reference_working240", ContactExtractor(fine)),
                           ("reference_working240", ContactExtractor(fine, reference=ref))]
        for key, ex in extractors:
            c = ex.extract(img)
            errs[key].append(math.inf if c is None else math.hypot(c.u - truth.u, c.v - truth.v))
    out = []
    for key, e in errs.items():
        a = np.asarray(e)
        out.append(summarise(f"error_480_{key}", a[np.isfinite(a)], "px", missed=int(np.sum(~np.isfinite(a)))))
        out.append(figure(f"within_2px_480_{key}", float(np.mean(a <= 2.0)), "fraction", n=int(a.size)))
    return out


def _real_set() -> list[dict]:
    """Figures on the real-image test set (tests/data/real_tactile; skipped when not shipped beside the code)."""
    from vitac.runtime.benches.real_tactile import DEFAULT_MANIFEST, measure_real_set
    from vitac.runtime.contact.calibration import SensorCalibration

    if not DEFAULT_MANIFEST.is_file():
        return []

    def calibrated(ref):
        e = ContactExtractor(ContactConfig(require_reference=True))
        if ref is not None:
            e.set_calibration(SensorCalibration.from_frames(ref, "real"))
        return e

    def plain(ref):
        return ContactExtractor(reference=ref) if ref is not None else ContactExtractor()

    out = []
    for name, factory in (("calibrated", calibrated), ("default", plain)):
        fig = measure_real_set(factory)["all"]
        for mode in ("with_reference", "none"):
            f = fig[mode]
            out.append(figure(f"real_{name}_{mode}_found", f["found"], "contacts", of=f["contacts"],
                              centre_error_median_px=f["centre_error_median_px"],
                              centre_error_max_px=f["centre_error_max_px"]))
            out.append(figure(f"real_{name}_{mode}_false", f["false_contacts"], "frames", of=f["no_contact_frames"]))
    return out


def run(options: BenchOptions) -> BenchReport:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return _run(options)
    finally:
        cv2.setNumThreads(threads)


def _run(options: BenchOptions) -> BenchReport:
    cfg = ContactConfig()
    n = options.n(2000, 200)
    warmup = 50
    n_frames = 8 if options.quick else 32
    report = BenchReport("contact", config={
        "opencv_threads": 1, "opencv": cv2.__version__, "frames": f"{n_frames} synthetic GelSight-like frames, cycled",
        "contact_config": cfg.model_dump(mode="json"), "repeats": n, "warmup": warmup})
    print("[bench contact] rendering frames ...", file=sys.stderr, flush=True)
    imgs480, refs480 = _frames(n_frames, 480, seed=1)

    ex = ContactExtractor(cfg)
    report.results.append(summarise("extract_480", time_calls(_cycled(lambda k: ex.extract(imgs480[k]), imgs480), n, warmup),
                                    "ms", reference=False))
    report.results.append(summarise("extract_480_cpu", _thread_time_calls(
        _cycled(lambda k: ex.extract(imgs480[k]), imgs480), n, warmup), "ms", reference=False, clock="thread CPU time"))
    # with a reference frame: one extractor per frame (as a sensor with its own reference)
    exs = [ContactExtractor(cfg, reference=r) for r in refs480]
    report.results.append(summarise("extract_480_reference",
                                    time_calls(_cycled(lambda k: exs[k].extract(imgs480[k]), imgs480), n, warmup),
                                    "ms", reference=True))
    for size in (240, 96):
        imgs, _ = _frames(n_frames, size, seed=1)
        exs_size = ContactExtractor(cfg)
        report.results.append(summarise(f"extract_{size}",
                                        time_calls(_cycled(lambda k, im=imgs: exs_size.extract(im[k]), imgs), n, warmup),
                                        "ms", reference=False))
    base = time_calls(_cycled(lambda k: paper_pipeline_full_resolution(imgs480[k], refs480[k]), imgs480),
                      max(20 if options.quick else 100, n // 4), 5)
    report.baselines.append(summarise("paper_pipeline_full_resolution_480", base, "ms", source="measured in this run"))
    report.results.append(figure("speedup_480", float(np.median(base)) / report.results[1]["median"], "x",
                                 note="baseline median / extract_480_reference median (both with a reference frame)"))
    # a real sensor's setting: a calibration (reference, noise, gel region), drift correction, regions
    from vitac.runtime.contact.calibration import SensorCalibration

    for refit in (1, 8):  # independent frames; a sensor stream (the robot's setting)
        ex_cal = []
        for r in refs480:
            e = ContactExtractor(ContactConfig(require_reference=True, drift_refit_frames=refit))
            e.set_calibration(SensorCalibration.from_frames(r, "bench"))
            ex_cal.append(e)
        report.results.append(summarise(f"extract_480_calibrated_refit{refit}",
                                        time_calls(_cycled(lambda k, ex=ex_cal: ex[k].extract(imgs480[k]), imgs480),
                                                   n, warmup), "ms", reference=True, calibration=True,
                                        drift_refit_frames=refit))
    report.results.extend(_real_set())
    print("[bench contact] accuracy ...", file=sys.stderr, flush=True)
    report.results.extend(_accuracy(16 if options.quick else 200, seed=2, finer=not options.quick))
    if not options.quick:  # what the 4x downscaling costs and buys: the same at 240 px working size
        fine = ContactExtractor(ContactConfig(working_size_px=240), reference=refs480[0])
        report.results.append(summarise("extract_480_reference_working240",
                                        time_calls(lambda: fine.extract(imgs480[0]), max(100, n // 4), warmup), "ms"))
    if not options.quick:
        from vitac.runtime.benches.codecs import measure_codecs
        print("[bench contact] codecs ...", file=sys.stderr, flush=True)
        for row in measure_codecs(n_tactile=40, n_top=0, sim=False):
            if row["frames"] != "synthetic tactile":
                continue
            name = row["codec"]
            report.results.append(figure(f"tactile_{name}_size", row["kB_per_frame"], "kB", n=row["n"]))
            report.results.append(figure(f"tactile_{name}_shift_max", row["shift_px_max"], "px", n=row["n"],
                                         median_shift_px=row["shift_px_median"], detection_flips=row["detection_flips"]))
    return report

"""Per-frame image codecs for episode files, measured: bytes per frame and what lossy coding does to contacts.

``python -m vitac.runtime.benches.codecs [--frames N] [--no-sim]`` prints the Markdown table
of ``docs/episode-compression.md``; :func:`measure_codecs` returns its rows and ``vitac
bench contact`` reports the tactile figures. Frames: synthetic GelSight-like tactile images
with known contact (:mod:`vitac.runtime.benches.synthetic_tactile`, random bands and blobs,
both polarities, markers, texture, noise), top-camera-like synthetic images, and — unless
``sim=False`` — tactile and top renders of the embedded simulator (every object preset,
frames along a wobbly trace) with the simulator's contact as truth. All at 480 x 480 RGB.

For each codec and frame kind: median bytes per frame, encode and decode time [ms], and for
tactile frames the contact-extraction error against the truth [px] (median and p99, with
and without a reference frame of the untouched gel), the shift against the extraction on
the lossless frame [px] (median, max), and detection flips (contact found on one, not the
other). Codecs are OpenCV's: PNG (zlib level 1, as the episode writer), JPEG at quality 75,
90, 95, and WebP (lossy q90, and lossless) where OpenCV has it.
"""
from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Iterator

import cv2
import numpy as np

from vitac.runtime.benches.synthetic_tactile import random_scene, render_reference, render_tactile, render_top
from vitac.runtime.contact import ContactExtractor

__all__ = ["CODECS", "measure_codecs", "codec_table", "sim_frames", "synthetic_frames"]

#: name -> (extension, OpenCV parameters, lossless)
CODECS: dict[str, tuple[str, list[int], bool]] = {
    "png-1": (".png", [cv2.IMWRITE_PNG_COMPRESSION, 1], True),
    "webp-lossless": (".webp", [cv2.IMWRITE_WEBP_QUALITY, 101], True),
    "jpeg-95": (".jpg", [cv2.IMWRITE_JPEG_QUALITY, 95], False),
    "jpeg-90": (".jpg", [cv2.IMWRITE_JPEG_QUALITY, 90], False),
    "jpeg-75": (".jpg", [cv2.IMWRITE_JPEG_QUALITY, 75], False),
    "webp-90": (".webp", [cv2.IMWRITE_WEBP_QUALITY, 90], False),
}

Frame = tuple[np.ndarray, np.ndarray | None, np.ndarray | None]  # image, reference, truth uv (NaN = none)


def _available(ext: str) -> bool:
    ok, _ = cv2.imencode(ext, np.zeros((8, 8, 3), np.uint8))
    return bool(ok)


def synthetic_frames(n_tactile: int, n_top: int, seed: int = 0) -> tuple[list[Frame], list[Frame]]:
    """(tactile, top) frames from the synthetic generators, tactile with reference and truth."""
    rng = np.random.default_rng(seed)
    tactile = []
    for _ in range(n_tactile):
        scene = random_scene(rng, 480)
        img, truth = render_tactile(scene)
        tactile.append((img, render_reference(scene), np.array([truth.u, truth.v])))
    top = [(render_top(480, seed=seed + k), None, None) for k in range(n_top)]
    return tactile, top


def sim_frames(per_preset: int, seed: int = 0) -> tuple[list[Frame], list[Frame]]:
    """(tactile, top) renders of the simulator along a wobbly trace of every object preset."""
    from vitac.runtime.sim.objects import PRESETS
    from vitac.runtime.sim.world import TracingWorld

    tactile, top = [], []
    dt = 0.004
    for name in PRESETS:
        w = TracingWorld(name, seed=seed)
        tcp = w.start_tcp_poses()
        start = tcp["right"].copy()
        e_v = (start @ w.transform_pad_to_tcp)[:3, 1]
        g = np.full(2, w.preset.thickness_m)
        for i in range(1, 25 * per_preset + 1):
            t = i * dt
            tcp["right"][:3, 3] = start[:3, 3] + 0.07 * t * w.layout.direction + 0.004 * math.sin(2.1 * t) * e_v
            w.step(dt, tcp, g)
            if not w.holding:
                break
            if i % 25 == 0:
                truth = w.truth()
                uv = truth.contact_uv_px if truth.contact_present else np.array([np.nan, np.nan])
                tactile.append((w.render_tactile(), w.tactile_reference(), np.asarray(uv, float)))
                top.append((w.render_top(480, 480), None, None))
    return tactile, top


def _code(image: np.ndarray, ext: str, params: list[int]) -> tuple[np.ndarray, int, float, float]:
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    t0 = time.perf_counter()
    ok, buf = cv2.imencode(ext, bgr, params)
    t1 = time.perf_counter()
    if not ok:
        raise RuntimeError(f"OpenCV cannot encode {ext}")
    out = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    t2 = time.perf_counter()
    return out, int(buf.size), (t1 - t0) * 1e3, (t2 - t1) * 1e3


def _extract_uv(extractor: ContactExtractor, image: np.ndarray) -> np.ndarray:
    c = extractor.extract(image)
    return np.array([np.nan, np.nan]) if c is None else np.array([c.u, c.v])


def _rows_for(kind: str, frames: list[Frame], codecs: dict[str, tuple[str, list[int], bool]]) -> Iterator[dict]:
    tactile = frames and frames[0][2] is not None
    plain = ContactExtractor()
    lossless_uv: list[tuple[np.ndarray, np.ndarray]] = []
    if tactile:
        for img, ref, _ in frames:
            lossless_uv.append((_extract_uv(plain, img), _extract_uv(ContactExtractor(reference=ref), img)))
    for name, (ext, params, lossless) in codecs.items():
        sizes, enc, dec = [], [], []
        err, err_ref, shift, flips = [], [], [], 0
        for k, (img, ref, truth) in enumerate(frames):
            decoded, size, te, td = _code(img, ext, params)
            sizes.append(size)
            enc.append(te)
            dec.append(td)
            if lossless and not np.array_equal(decoded, img):
                raise RuntimeError(f"codec {name} did not round-trip a frame exactly")
            if not tactile:
                continue
            uv = _extract_uv(plain, decoded)
            uv_ref = _extract_uv(ContactExtractor(reference=ref), decoded)  # reference stored losslessly
            for got, base in ((uv, lossless_uv[k][0]), (uv_ref, lossless_uv[k][1])):
                if np.isnan(got[0]) != np.isnan(base[0]):
                    flips += 1
                elif not np.isnan(got[0]):
                    shift.append(float(np.hypot(*(got - base))))
            if not np.isnan(truth[0]):
                err.append(float(np.hypot(*(uv - truth))) if not np.isnan(uv[0]) else math.inf)
                err_ref.append(float(np.hypot(*(uv_ref - truth))) if not np.isnan(uv_ref[0]) else math.inf)
        row = {"frames": kind, "codec": name, "n": len(frames), "lossless": lossless,
               "kB_per_frame": float(np.median(sizes)) / 1e3,
               "ratio_vs_raw": float(frames[0][0].nbytes / np.median(sizes)),
               "encode_ms": float(np.median(enc)), "decode_ms": float(np.median(dec))}
        if tactile:
            row.update({"error_px_median": float(np.median(err)) if err else math.nan,
                        "error_px_p99": float(np.percentile(err, 99)) if err else math.nan,
                        "error_ref_px_median": float(np.median(err_ref)) if err_ref else math.nan,
                        "error_ref_px_p99": float(np.percentile(err_ref, 99)) if err_ref else math.nan,
                        "shift_px_median": float(np.median(shift)) if shift else 0.0,
                        "shift_px_max": float(np.max(shift)) if shift else 0.0,
                        "detection_flips": flips})
        yield row


def measure_codecs(n_tactile: int = 40, n_top: int = 10, sim: bool = True, sim_per_preset: int = 8, seed: int = 0,
                   progress: Callable[[str], None] | None = None) -> list[dict]:
    """Rows of the codec study (see the module docstring); OpenCV single-threaded while measuring."""
    codecs = {k: v for k, v in CODECS.items() if _available(v[0])}
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        groups = []
        syn_t, syn_top = synthetic_frames(n_tactile, n_top, seed)
        groups += [("synthetic tactile", syn_t), ("synthetic top", syn_top)]
        if sim:
            sim_t, sim_top = sim_frames(sim_per_preset, seed)
            groups += [("sim tactile", sim_t), ("sim top", sim_top[::2])]
        rows = []
        for kind, frames in groups:
            if not frames:
                continue
            if progress:
                progress(f"codecs: {kind} ({len(frames)} frames)")
            rows.extend(_rows_for(kind, frames, codecs))
        return rows
    finally:
        cv2.setNumThreads(threads)


def codec_table(rows: list[dict]) -> str:
    """The rows as a Markdown table."""
    head = ("| frames | codec | kB/frame | x smaller than raw | encode ms | decode ms | contact error px, no ref "
            "(median / p99) | with ref (median / p99) | shift vs lossless px (median / max) | detection flips |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        if "error_px_median" in r:
            acc = (f"{r['error_px_median']:.2f} / {r['error_px_p99']:.2f} | {r['error_ref_px_median']:.2f} / "
                   f"{r['error_ref_px_p99']:.2f} | {r['shift_px_median']:.2f} / {r['shift_px_max']:.2f} | "
                   f"{r['detection_flips']}")
        else:
            acc = "- | - | - | -"
        lines.append(f"| {r['frames']} ({r['n']}) | {r['codec']} | {r['kB_per_frame']:.0f} | {r['ratio_vs_raw']:.1f} | "
                     f"{r['encode_ms']:.2f} | {r['decode_ms']:.2f} | {acc} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40, help="synthetic tactile frames")
    parser.add_argument("--no-sim", action="store_true", help="skip the simulator renders")
    args = parser.parse_args(argv)
    import sys
    rows = measure_codecs(n_tactile=args.frames, n_top=max(2, args.frames // 4), sim=not args.no_sim,
                          progress=lambda m: print(m, file=sys.stderr, flush=True))
    print(codec_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""`vitac bench contact` reports its figures in the shared format; the codec study measures what it claims."""
from __future__ import annotations

import json

import cv2
import numpy as np

from vitac.runtime.bench import BenchOptions
from vitac.runtime.benches import contact as contact_bench
from vitac.runtime.benches.codecs import CODECS, codec_table, measure_codecs
from vitac.runtime.benches.synthetic_tactile import TactileScene, render_tactile


def test_contact_bench_reports_timings_accuracy_and_baseline():
    """A quick run has extract_480/240/96 timings, the full-resolution baseline and accuracy, as JSON."""
    threads = cv2.getNumThreads()
    report = contact_bench.run(BenchOptions(quick=True, repeats=3))
    doc = json.loads(json.dumps(report.to_dict()))
    names = {r["name"] for r in doc["results"]}
    assert {"extract_480", "extract_480_reference", "extract_240", "extract_96", "speedup_480",
            "error_480_no_reference", "error_480_reference"} <= names
    for r in doc["results"]:
        assert {"name", "unit", "median", "n"} <= set(r) and np.isfinite(r["median"])
    timing = next(r for r in doc["results"] if r["name"] == "extract_480")
    assert timing["unit"] == "ms" and {"p90", "p99"} <= set(timing)
    assert doc["baselines"][0]["source"] == "measured in this run"
    assert doc["config"]["opencv_threads"] == 1
    assert cv2.getNumThreads() == threads              # restored after the bench


def test_codec_study_rows_lossless_exact_and_lossy_smaller():
    """Lossless codecs shift no contact; every lossy codec is smaller than PNG; the table has a row per codec."""
    rows = measure_codecs(n_tactile=4, n_top=1, sim=False, seed=3)
    tactile = {r["codec"]: r for r in rows if r["frames"] == "synthetic tactile"}
    assert "png-1" in tactile and "jpeg-90" in tactile and set(tactile) <= set(CODECS)
    for name, r in tactile.items():
        if r["lossless"]:
            assert r["shift_px_max"] == 0.0 and r["detection_flips"] == 0
        else:
            assert r["kB_per_frame"] < tactile["png-1"]["kB_per_frame"]
        assert r["error_ref_px_median"] < 2.0
    table = codec_table(rows)
    assert table.count("\n") == len(rows) + 1 and "jpeg-90" in table


def test_lossy_coding_changes_pixels_so_the_shift_measure_can_fail():
    """JPEG really alters a tactile frame (the shift figures measure something)."""
    img, _ = render_tactile(TactileScene())
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 75])
    assert ok and not np.array_equal(cv2.imdecode(buf, cv2.IMREAD_COLOR), img)

"""The real-image tactile test set (tests/data/real_tactile/) is valid, licensed and measurable.

Structural checks only: every image is present, sourced and licensed, every label lies inside
its image, every reference matches its frame's size. The current extractor's figures are
measured and printed (``pytest -s``); acceptance thresholds are added with the new extractor.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from vitac.runtime.benches.real_tactile import (DEFAULT_MANIFEST, MODES, format_figures, load_manifest,
                                                measure_real_set, validate_manifest)
from vitac.runtime.contact import ContactExtractor

SET_DIR = DEFAULT_MANIFEST.parent
MAX_SET_BYTES = 5 * 1024 * 1024


@pytest.fixture(scope="module")
def manifest():
    return load_manifest()


def test_manifest_is_valid(manifest):
    data, root = manifest
    assert root == SET_DIR
    assert validate_manifest(data, root) == []


def test_every_image_is_shipped_and_licensed(manifest):
    data, root = manifest
    listed = {im["file"] for im in data["images"]}
    shipped = {p.name for p in root.glob("*.png")}
    assert listed == shipped, f"unlisted: {shipped - listed}, missing: {listed - shipped}"
    for im in data["images"]:
        assert im["repository"].startswith("https://github.com/"), im["file"]
        assert (root / im["licence_copy"]).is_file(), im["file"]
        assert im["real_capture"] != im["derived"], im["file"]


def test_set_is_small():
    total = sum(p.stat().st_size for p in SET_DIR.rglob("*") if p.is_file())
    assert total < MAX_SET_BYTES, f"{total / 1e6:.1f} MB"


def test_set_covers_contacts_and_no_contact_frames(manifest):
    data, _ = manifest
    real = [im for im in data["images"] if not im["derived"]]
    assert sum(im["contact"] for im in real) >= 10
    assert sum(not im["contact"] for im in real) >= 3
    kinds = {im["sensor_kind"] for im in real}
    assert {"gelsight_mini", "digit"} <= kinds


def test_measure_current_extractor(manifest):
    data, _ = manifest
    figures = measure_real_set(lambda ref: ContactExtractor(reference=ref))
    print()
    print(format_figures(figures))
    real = [im for im in data["images"] if not im["derived"]]
    # every real frame is measured without a reference, and with each listed reference
    none = [r for r in figures["frames"] if r["mode"] == "none"]
    assert sorted(r["file"] for r in none) == sorted(im["file"] for im in real)
    expected_runs = len(real) + sum(len(v) for im in real for v in im["references"].values())
    assert len(figures["frames"]) == expected_runs
    for sensor, modes in figures["per_sensor"].items():
        assert set(modes) <= set(MODES) | {"with_reference"}
        for s in modes.values():
            assert 0 <= s["found"] <= s["contacts"] and 0 <= s["false_contacts"] <= s["no_contact_frames"]
    json.dumps(figures)  # serialisable, for `vitac bench contact`


def test_measure_reads_a_manifest_path(tmp_path: Path, manifest):
    data, root = manifest
    keep = ("gsmini_a_ref.png", "gsmini_a_bead.png")
    images = []
    for im in data["images"]:
        if im["file"] in keep:
            refs = {k: [r for r in v if r in keep] for k, v in im["references"].items()}
            images.append(dict(im, references=refs))
    one = dict(data, images=images)
    (tmp_path / "manifest.json").write_text(json.dumps(one))
    for im in one["images"]:
        (tmp_path / im["file"]).write_bytes((root / im["file"]).read_bytes())
    calls = []

    def factory(ref):
        calls.append(ref is None)

        class Never:
            def extract(self, rgb):
                return None
        return Never()

    figures = measure_real_set(factory, tmp_path / "manifest.json")
    assert figures["all"]["none"]["contacts"] == 1 and figures["all"]["none"]["found"] == 0
    assert figures["all"]["none"]["false_contacts"] == 0
    assert figures["all"]["same_session"]["found_text"] == "0 of 1"


def _calibrated_factory(reference):
    """A real sensor's extractor: calibrated from its (one) reference frame, refusing without one."""
    from vitac.runtime.contact import ContactConfig
    from vitac.runtime.contact.calibration import SensorCalibration

    ex = ContactExtractor(ContactConfig(require_reference=True))
    if reference is not None:
        ex.set_calibration(SensorCalibration.from_frames(reference, "test"))
    return ex


def test_calibrated_extractor_meets_the_acceptance_on_the_real_set():
    """Issue 15's acceptance on our set: with a calibration from a no-contact frame, every labelled contact
    within tolerance and no false contact (references from another unit included); without any reference,
    no contact reported on any frame (the extractor refuses)."""
    from vitac.runtime.benches.real_tactile import measure_real_set

    fig = measure_real_set(_calibrated_factory)
    with_ref, none = fig["all"]["with_reference"], fig["all"]["none"]
    assert with_ref["found"] == with_ref["contacts"] == 13, format_figures(fig)
    assert with_ref["false_contacts"] == 0, format_figures(fig)
    assert fig["all"]["other_unit"]["false_contacts"] == 0
    assert none["false_contacts"] == 0 and none["found"] == 0 and none["refused"] == none["contacts"] + 4

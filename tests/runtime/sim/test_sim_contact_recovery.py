"""The project's contact extraction recovers the rendered contact (<= 3 px on >= 99 % of frames).

Frames come from simulated traces of every preset: the right gripper follows the object with
a lateral wobble (+-5 mm across, +-6 deg about the pad normal) and a slow drift, as a
teleoperator does, until the object is lost; rendered at 30 Hz at 480 x 480. The extractor
sees pixels only; the truth is the simulator's imprint centroid.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from vitac.runtime.contact import ContactExtractor
from vitac.runtime.sim.objects import PRESETS
from vitac.runtime.sim.world import TracingWorld

DT = 0.004


def _frames(name: str, seed: int, max_s: float = 6.0):
    """(truth, tactile image, world) at 30 Hz along a wobbly trace."""
    w = TracingWorld(name, seed=seed)
    tcp = w.start_tcp_poses()
    start = tcp["right"].copy()
    axes = (start @ w.transform_pad_to_tcp)[:3, :3]
    e_v, e_n = axes[:, 1], axes[:, 2]
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * math.pi, 2)
    speed = rng.uniform(0.05, 0.09)
    g = np.full(2, w.preset.thickness_m)
    k = np.array([[0, -e_n[2], e_n[1]], [e_n[2], 0, -e_n[0]], [-e_n[1], e_n[0], 0]])
    n_steps = int(max_s / DT)
    for i in range(1, n_steps + 1):
        t = i * DT
        a = math.radians(6.0) * math.sin(1.3 * t + phase[1])
        rot = np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k
        tcp["right"][:3, :3] = rot @ start[:3, :3]
        # follow the true line, minus the hem drift, plus the wobble
        tcp["right"][:3, 3] = (start[:3, 3] + speed * t * w.layout.direction
                               + (0.005 * math.sin(2.1 * t + phase[0]) + w.drift_m) * e_v)
        w.step(DT, tcp, g)
        if i % 8 == 0:  # 31.25 Hz
            yield w.truth(), w.render_tactile(), w
        if not w.holding:
            break
    # then the object is released (if it was not lost yet): frames without contact
    for _ in range(3):
        w.step(DT, tcp, np.array([w.preset.thickness_m, 0.03]))
        yield w.truth(), w.render_tactile(), w


@pytest.mark.parametrize("use_reference", [False, True], ids=["tophat", "reference"])
def test_extraction_recovers_the_rendered_contact(use_reference):
    """>= 99 % of contact frames are recovered within 3 px (and 2 deg); frames without contact give None.

    The direction is checked where the object runs on past the contact (``remaining_m > 0``):
    once its free end has reached the contact point the imprint is the end's rounded cap,
    whose fitted axis is not the object's (all 22 frames over 2 deg of 2,111 were there; the
    0.30 m napkin, session 12, reaches its end inside the 6 s trace).

    ``tophat``: the extractor's defaults (no reference frame, as the expert and labeller use
    it); ``reference``: with a frame of the untouched gel, as real sensors are used.
    """
    errors, angle_errors, missed, false_contacts, no_contact_frames = [], [], 0, 0, 0
    for name in PRESETS:
        for seed in (0, 1):
            extractor = None
            for truth, image, world in _frames(name, seed):
                if extractor is None:
                    extractor = ContactExtractor(reference=world.tactile_reference() if use_reference else None)
                found = extractor.extract(image)
                if truth.contact_present:
                    if found is None:
                        missed += 1
                        errors.append(math.inf)
                    else:
                        errors.append(float(np.hypot(found.u - truth.contact_uv_px[0], found.v - truth.contact_uv_px[1])))
                        if truth.remaining_m > 0:  # past the free end the imprint is the end's cap: no direction
                            d = (found.angle_rad - truth.angle_rad + math.pi / 2) % math.pi - math.pi / 2
                            angle_errors.append(abs(d))
                else:
                    no_contact_frames += 1
                    false_contacts += found is not None
    errors = np.array(errors)
    assert len(errors) > 1500
    rate = float(np.mean(errors <= 3.0))
    assert rate >= 0.99, f"{rate:.3%} within 3 px ({missed} missed, median {np.median(errors):.2f} px)"
    assert no_contact_frames >= 3 * 2 * len(PRESETS) and false_contacts == 0
    assert np.mean(np.array(angle_errors) <= math.radians(2.0)) >= 0.99  # the imprint's direction too


def test_no_contact_renders_give_no_contact():
    """Dropped or released objects, on every preset, render a gel the extractor finds empty."""
    extractor = ContactExtractor()
    for name in PRESETS:
        w = TracingWorld(name, seed=3)
        tcp = w.start_tcp_poses()
        w.step(DT, tcp, np.array([w.preset.thickness_m, 0.03]))  # right gripper opened: dropped
        assert not w.truth().contact_present and np.all(np.isnan(w.truth().contact_uv_px))
        for _ in range(3):
            w.step(DT, tcp, np.array([w.preset.thickness_m, 0.03]))
            assert extractor.extract(w.render_tactile()) is None
        assert extractor.extract(w.tactile_reference()) is None

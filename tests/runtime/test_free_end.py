"""The object's free end in the tactile image (runtime/contact/free_end.py) and the stop rule that uses it."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vitac.runtime.contact import ContactExtractor, FreeEnd, find_free_end
from vitac.runtime.control.completion_stop import CompletionStop
from vitac.runtime.errors import ConfigError

N = 96
CENTRE = (N - 1) / 2


def _band(p0, p1, width=9, n=N):
    """A mask with a band of ``width`` px (round caps) between two points (u, v)."""
    mask = np.zeros((n, n), np.uint8)
    cv2.line(mask, tuple(int(round(x)) for x in p0), tuple(int(round(x)) for x in p1), 255, width)
    return mask


@pytest.mark.parametrize("u_end", [30.0, 47.5, 70.0])
def test_a_band_from_the_left_edge_ends_where_its_centre_line_ends(u_end):
    """The end of the centre line to within 1 px; ``ahead`` is its distance past the image centre."""
    end = find_free_end(_band((-5, 40), (u_end, 40)))
    assert end is not None
    assert end.u == pytest.approx(u_end, abs=1.0) and end.v == pytest.approx(40, abs=0.5)
    assert end.direction[0] == pytest.approx(1.0, abs=1e-3)
    assert end.ahead_px == pytest.approx(u_end - CENTRE, abs=1.0)
    assert end.ahead_fraction == pytest.approx(end.ahead_px / N)


def test_the_end_is_on_whichever_side_the_band_stops():
    """A band coming in from the right that stops inside points towards -u."""
    end = find_free_end(_band((N + 5, 60), (40, 50)))
    assert end is not None and end.direction[0] < -0.95
    assert end.u == pytest.approx(40, abs=1.0) and end.v == pytest.approx(50, abs=1.0)


def test_a_band_along_the_bottom_border_still_shows_its_end():
    """Touching the border it runs along does not clip the end (only a border it could leave through does)."""
    end = find_free_end(_band((-5, N - 3), (60, N - 3)))
    # the border clips the band's width, so the cap radius taken off is 0.6 px short
    assert end is not None and end.u == pytest.approx(60, abs=1.5)


@pytest.mark.parametrize("mask", [
    _band((-5, 40), (N + 5, 48)),                                    # crosses the pad
    _band((-5, 30), (80, N + 5)),                                    # leaves through the bottom edge
    _band((25, 45), (70, 50)),                                       # both ends inside: not anchored
    cv2.circle(np.zeros((N, N), np.uint8), (48, 48), 12, 255, -1),   # a round press
    np.zeros((N, N), np.uint8),                                      # nothing
], ids=["crossing", "corner-exit", "floating", "blob", "empty"])
def test_no_free_end_without_one_band_that_stops_inside(mask):
    assert find_free_end(mask) is None


def test_working_pixels_map_back_to_input_pixels():
    """A mask at half resolution (f = 2) reports input pixels: u = 2 u_w + 0.5."""
    end = find_free_end(_band((-5, 20), (30, 20), width=5, n=48), f=2, image_width_px=96)
    assert end is not None and end.image_width_px == 96
    assert end.u == pytest.approx(2 * 30 + 0.5, abs=2.0)
    assert end.ahead_px == pytest.approx(2 * 30 + 0.5 - CENTRE, abs=2.0)


def test_the_extractor_finds_the_end_of_a_rendered_napkin_and_none_mid_trace():
    """On the geometric simulator's 96 px napkin trace: the end found within 3.5 mm of the truth
    wherever the truth has it 0-8 mm ahead of the pad centre; none while > 15 mm is left.

    The geometric renderer's imprint stops 1.5 mm (rods) to 3 mm (this hem) short of its
    truth's end; on the MuJoCo engine's renders, from the physical state, the median error
    is under 1 mm (runtime/contact/free_end.py).
    """
    from vitac.runtime.sim.world import TracingWorld

    world = TracingWorld("napkin", seed=4)
    tcp = world.start_tcp_poses()
    start, grip = tcp["right"].copy(), np.full(2, world.preset.thickness_m)
    extractor = ContactExtractor(reference=cv2.resize(world.tactile_reference(), (N, N), interpolation=cv2.INTER_AREA))
    near = far = 0
    for i in range(1, 1500):  # 6 s at 4 ms, following the line at 5 cm/s (and the hem's drift)
        tcp["right"][:3, 3] = start[:3, 3] + 0.05 * i * 0.004 * world.layout.direction
        world.step(0.004, tcp, grip)
        if not world.holding:
            break
        truth = world.truth()
        if i % 8 or not truth.contact_present:
            continue
        contact, end = extractor.extract_with_free_end(
            cv2.resize(world.render_tactile(), (N, N), interpolation=cv2.INTER_AREA))
        assert contact is not None
        if 0.0 < truth.remaining_m <= 0.008:  # past the centre the end leaves the pad, as it should
            near += 1
            assert end is not None, truth
            assert end.ahead_fraction * world.pad.width_m == pytest.approx(truth.remaining_m, abs=3.5e-3)
        elif truth.remaining_m > 0.015:
            far += 1
            assert end is None, truth
    assert near >= 5 and far >= 50


def _end(ahead_fraction: float) -> FreeEnd:
    return FreeEnd(u=0.0, v=0.0, direction=(1.0, 0.0), ahead_px=ahead_fraction * N, width_px=8.0, image_width_px=N)


@pytest.mark.parametrize("name", ["gsmini_a_bead.png", "gsmini_a_key.png", "gsmini_a_seed.png", "gsmini_b_ball.png"])
def test_no_end_on_real_gelsight_imprints_that_lie_wholly_inside_the_pad(name):
    """Real GelSight Mini frames (tests/data/real_tactile): a bead, a key, seeds, a ball.

    Each imprint lies inside the pad (no side of it leaves the image), so there is no free end
    to report, with the frame's own no-contact reference (the ball: another session's). None of
    the set's frames shows an object's end; docs/controller.md lists the frames where the cue
    does report one (the coin's rim, six DIGIT tiles against a derived reference).
    """
    from vitac.runtime.benches.real_tactile import load_image, load_manifest

    manifest, root = load_manifest()
    entry = next(im for im in manifest["images"] if im["file"] == name)
    refs = entry["references"]
    ref_file = (refs.get("same_session") or refs.get("other_session"))[0]
    extractor = ContactExtractor(reference=load_image(root, ref_file))
    contact, end = extractor.extract_with_free_end(load_image(root, name))
    assert contact is not None, f"{name}: the contact itself is found"
    assert end is None, f"{name}: a free end reported at ({end.u:.0f}, {end.v:.0f}) on an imprint inside the pad"


def test_the_tactile_end_stops_only_past_the_gate_within_the_margin_for_n_steps():
    """The end counts once Î >= gate and it is within the margin; a step without it resets the count."""
    rule = CompletionStop(0.985, 3, tactile_end_gate=0.7, tactile_end_margin=0.33)
    seen, near = _end(0.1), _end(0.45)
    steps = [(0.6, seen), (0.75, seen), (0.76, near), (0.77, seen), (0.78, None), (0.8, seen), (0.81, seen)]
    assert [rule.update(c, e) for c, e in steps] == [False] * 7
    assert rule.update(0.82, seen) and rule.reason == "tactile_end"


def test_without_a_gate_the_end_is_ignored_and_the_completion_rule_names_itself():
    rule = CompletionStop(0.95, 2)
    assert not any(rule.update(0.9, _end(0.0)) for _ in range(5))
    assert rule.update(0.96) is False and rule.update(0.97) and rule.reason == "completion"
    rule.reset()
    assert rule.reason == "" and rule.consecutive == rule.consecutive_end == 0


def test_bad_tactile_end_settings_name_the_field():
    with pytest.raises(ConfigError, match="tactile_end_gate"):
        CompletionStop(0.985, 3, tactile_end_gate=1.5)
    with pytest.raises(ConfigError, match="tactile_end_margin"):
        CompletionStop(0.985, 3, tactile_end_gate=0.7, tactile_end_margin=math.inf)


def test_the_bundled_policy_stops_at_a_shorter_unseen_napkin_by_touch():
    """The geometric bundled policy over-traces the 0.30 m napkin (its head reads it as a seen 0.38 m
    object); with the tactile end the same scenes stop there, holding it, and the stop says why."""
    from vitac.runtime.evaluation.config import EvalConfig
    from vitac.runtime.evaluation.run import run_evaluation

    plan = {"objects": ("napkin",), "trials": 2, "seed": 0}
    paper = run_evaluation(EvalConfig(**plan), progress=False).trials
    touch = run_evaluation(EvalConfig(**plan, controller={"tactile_end_gate": 0.7}), progress=False).trials
    assert [t["outcome"] for t in paper] == ["over_tracing"] * 2, paper
    assert [(t["outcome"], t["stop_reason"]) for t in touch] == [("success", "tactile_end")] * 2, touch
    assert all(abs(t["end_error_m"]) < 0.015 for t in touch), touch


def test_the_live_view_draws_the_end_as_a_bar_across_the_band():
    """draw_contact marks the free end in its own colour, across the band at the end; nothing else changes."""
    from vitac.runtime.contact import draw_contact

    image = np.zeros((N, N, 3), np.uint8)
    end = FreeEnd(u=60.0, v=40.0, direction=(1.0, 0.0), ahead_px=12.5, width_px=8.0, image_width_px=N)
    out = draw_contact(image, None, free_end=end)
    marked = np.argwhere((out == (255, 220, 0)).all(axis=2))
    assert len(marked) > 0 and image.sum() == 0
    assert np.abs(marked[:, 1] - 60).max() <= 2 and marked[:, 0].min() <= 34 and marked[:, 0].max() >= 46
    assert np.array_equal(draw_contact(image, None), image)

"""The shared crop/resize pipeline is exact, refuses bad images, and round-trips its settings."""
from __future__ import annotations

import json

import numpy as np
import pytest

from vitac.runtime.config import build_config
from vitac.runtime.errors import ConfigError, InputError
from vitac.runtime.preprocessing import ImagePreprocessing


def _image(h: int = 480, w: int = 640, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_default_output_is_480_square_rgb_uint8():
    """The default settings give the paper's 480 x 480 RGB uint8 input from any frame."""
    out = ImagePreprocessing().apply(_image(720, 1280))
    assert out.shape == (480, 480, 3) and out.dtype == np.uint8 and out.flags["C_CONTIGUOUS"]


def test_crop_without_resize_is_the_exact_patch_and_a_copy():
    """A crop whose size equals the output is returned pixel for pixel, not as a view."""
    img = _image()
    pre = ImagePreprocessing(crop=(100, 50, 200, 120), size=(200, 120))
    out = pre.apply(img)
    np.testing.assert_array_equal(out, img[50:170, 100:300])
    out[0, 0] = 0
    assert not np.shares_memory(out, img)


def test_area_downscale_is_the_block_mean_and_keeps_channel_order():
    """Halving with "area" averages 2x2 blocks channel by channel (RGB order untouched)."""
    img = np.zeros((4, 4, 3), np.uint8)
    img[:2, :2] = (200, 100, 0)        # top-left block red-ish
    img[2:, 2:, 2] = 80                 # bottom-right block blue
    out = ImagePreprocessing(size=(2, 2)).apply(img)
    np.testing.assert_array_equal(out[0, 0], (200, 100, 0))
    np.testing.assert_array_equal(out[1, 1], (0, 0, 80))
    np.testing.assert_array_equal(out[0, 1], (0, 0, 0))


def test_pixel_mapping_matches_the_resampling():
    """source_to_output_px maps a bright dot to where the resized image shows it, and inverts."""
    vv, uu = np.mgrid[:300, :400]
    dot = 255 * np.exp(-((uu - 250.3) ** 2 + (vv - 150.6) ** 2) / (2 * 4.0 ** 2))   # smooth dot at (250.3, 150.6)
    img = np.repeat(np.rint(dot).astype(np.uint8)[..., None], 3, axis=2)
    pre = ImagePreprocessing(crop=(100, 60, 300, 180), size=(120, 72))
    out = pre.apply(img).astype(float)[..., 0]
    vv, uu = np.mgrid[:out.shape[0], :out.shape[1]]
    centroid = np.array([(out * uu).sum(), (out * vv).sum()]) / out.sum()
    mapped = pre.source_to_output_px(np.array([250.3, 150.6]), img.shape)
    np.testing.assert_allclose(centroid, mapped, atol=0.05)
    np.testing.assert_allclose(pre.output_to_source_px(mapped, img.shape), [250.3, 150.6])


@pytest.mark.parametrize("bad, what", [
    (np.zeros((480, 480, 3), np.float32), "float32"),
    (np.zeros((480, 480), np.uint8), "(480, 480)"),
    (np.zeros((480, 480, 4), np.uint8), "(480, 480, 4)"),
    (np.zeros((2, 480, 480, 3), np.uint8), "(2, 480, 480, 3)"),
])
def test_wrong_dtype_or_shape_is_an_input_error_naming_the_image(bad, what):
    """Non-uint8 or non-(H, W, 3) images are refused with the argument name and what was given."""
    with pytest.raises(InputError) as exc:
        ImagePreprocessing().apply(bad)
    assert exc.value.name == "image" and what in str(exc.value)


def test_non_array_is_an_input_error():
    """A list is not an image."""
    with pytest.raises(InputError, match="image"):
        ImagePreprocessing().apply([[0, 0, 0]])


def test_crop_outside_the_image_is_an_input_error():
    """A crop box reaching past the frame names the box and the frame size."""
    pre = ImagePreprocessing(crop=(500, 0, 200, 100), size=(100, 100))
    with pytest.raises(InputError) as exc:
        pre.apply(_image(480, 640))
    assert "(500, 0, 200, 100)" in str(exc.value) and "640 x 480" in str(exc.value)


@pytest.mark.parametrize("data, field", [
    ({"crop": [-1, 0, 10, 10]}, "crop"),
    ({"crop": [0, 0, 0, 10]}, "crop"),
    ({"size": [0, 480]}, "size"),
    ({"interpolation": "cubic"}, "interpolation"),
    ({"resize": [480, 480]}, "resize"),
])
def test_invalid_settings_are_config_errors_naming_the_field(data, field):
    """Negative corners, empty crops or sizes, unknown filters and unknown keys name their field."""
    with pytest.raises(ConfigError) as exc:
        build_config(ImagePreprocessing, data, "model.onnx")
    assert exc.value.field.startswith(field) and "model.onnx" in str(exc.value)


def test_settings_round_trip_through_json_metadata():
    """to_metadata -> JSON -> from_metadata gives equal settings and identical output."""
    pre = ImagePreprocessing(crop=(8, 16, 320, 240), size=(160, 120), interpolation="linear")
    back = ImagePreprocessing.from_metadata(json.loads(json.dumps(pre.to_metadata())))
    assert back == pre and back.model_dump() == pre.model_dump()
    img = _image()
    np.testing.assert_array_equal(back.apply(img), pre.apply(img))
    assert ImagePreprocessing.from_metadata(ImagePreprocessing().to_metadata()) == ImagePreprocessing()


def test_start_frame_puts_the_runs_first_frame_beside_the_current_one():
    """``network_image`` is ``[frame | start]`` (H, 2W, 3); without ``start_frame`` it is the frame itself."""
    pre = ImagePreprocessing(size=(64, 48), start_frame=True)
    assert pre.input_size == (128, 48) and pre.input_shape() == (48, 128, 3) and pre.output_shape() == (48, 64, 3)
    frames = [_image(seed=s) for s in range(3)]
    out = pre.network_image(pre.apply(frames[2]), pre.apply(frames[0]))
    assert out.shape == (48, 128, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[:, :64], pre.apply(frames[2]))
    np.testing.assert_array_equal(out[:, 64:], pre.apply(frames[0]))
    np.testing.assert_array_equal(pre.episode_image(lambda i: frames[i], 2), out)  # frame 0 is the start
    with pytest.raises(InputError, match="start"):
        pre.network_image(pre.apply(frames[2]))
    with pytest.raises(InputError, match="start"):
        pre.network_image(pre.apply(frames[2]), frames[0])  # unprocessed
    single = ImagePreprocessing(size=(64, 48))
    assert single.input_size == (64, 48)
    one = single.apply(frames[1])
    assert single.network_image(one, None) is one
    back = ImagePreprocessing.from_metadata(json.loads(json.dumps(pre.to_metadata())))
    assert back == pre and back.start_frame

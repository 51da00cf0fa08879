"""The MuJoCo renderer pool: freed together when the environment closes; a frame never read back is rendered again."""
from __future__ import annotations

import logging
import os
import threading

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before the first import of mujoco (offscreen rendering)
mujoco = pytest.importorskip("mujoco")

from vitac.runtime.errors import SimError  # noqa: E402
from vitac.runtime.sim.mujoco.renderers import RGB_SENTINEL, RendererPool  # noqa: E402
from vitac.runtime.sim.sim_config import sim_config_for  # noqa: E402

XML = """<mujoco><worldbody><light pos="0 0 3"/><geom type="plane" size="1 1 .1" rgba=".2 .4 .6 1"/>
<geom type="box" pos="0 0 .05" size=".05 .05 .05"/><camera name="c" pos="0 0 .3" xyaxes="1 0 0 0 1 0"/>
</worldbody></mujoco>"""


@pytest.fixture()
def scene():
    m = mujoco.MjModel.from_xml_string(XML)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


class _Unread:
    """A renderer whose first ``misses`` renders leave ``out`` as it was (a read-back with no current context)."""

    def __init__(self, real, misses: int):
        self.real, self.misses = real, misses

    def render(self, out=None):
        if self.misses > 0:
            self.misses -= 1
            return out
        return self.real.render(out=out)

    def __getattr__(self, name):
        return getattr(self.real, name)


def test_depth_and_rgb_render_and_the_pool_closes_every_threads_renderer(scene):
    """Each thread gets its own renderer; close() frees them all (from another thread) and is idempotent."""
    m, d = scene
    pool = RendererPool(m)
    depth = pool.depth(d, "c", 30, 40)
    assert depth.dtype == np.float32 and np.isfinite(depth).all()
    assert 0.2 - 1e-3 < depth.min() and depth.max() < 0.3 + 1e-3  # the box top at 0.2 m, the floor at 0.3 m
    rgb = pool.rgb(d, "c", 30, 40)
    assert rgb.shape == (30, 40, 3) and rgb.std() > 1
    worker = threading.Thread(target=lambda: pool.rgb(d, "c", 30, 40))
    worker.start()
    worker.join()  # the thread ends with its context current, as a lockstep trial's does
    renderers = list(pool._renderers.values())
    assert len(renderers) == 2
    pool.close()
    assert all(r._mjr_context is None for r in renderers)
    pool.close()
    with pytest.raises(SimError, match="closed"):
        pool.rgb(d, "c", 30, 40)


@pytest.mark.parametrize("kind", ["depth", "rgb"])
def test_a_frame_never_read_back_is_rendered_again_then_an_error(scene, caplog, kind):
    """The sentinel left in the buffer (NaN depth, an all-sentinel RGB image) means no read-back: render
    again with a warning; past the retries, a SimError naming the camera and MUJOCO_GL."""
    m, d = scene
    pool = RendererPool(m, retries=2)
    good = getattr(pool, kind)(d, "c", 30, 40)
    key = next(iter(pool._renderers))
    real = pool._renderers[key]
    pool._renderers[key] = _Unread(real, misses=2)
    with caplog.at_level(logging.WARNING):
        again = getattr(pool, kind)(d, "c", 30, 40)
    np.testing.assert_array_equal(again, good)
    assert pool.rerenders == 2 and "returned no image" in caplog.text
    pool._renderers[key] = _Unread(real, misses=3)
    with pytest.raises(SimError, match=r"no 'c' image in 3 tries.*MUJOCO_GL"):
        getattr(pool, kind)(d, "c", 30, 40)
    real.close()


def test_an_ended_threads_renderer_is_closed_when_the_next_is_made(scene):
    """A daemon traces each run in a new thread: the renderers of threads that ended do not pile up."""
    m, d = scene
    pool = RendererPool(m)
    made = []
    for _ in range(3):
        worker = threading.Thread(target=lambda: made.append(pool.rgb(d, "c", 30, 40)))
        worker.start()
        worker.join()
    assert len(made) == 3 and len(pool._renderers) == 1  # only the last thread's
    first = RendererPool(m)
    first.rgb(d, "c", 30, 40)
    np.testing.assert_array_equal(made[-1], first.rgb(d, "c", 30, 40))  # the same image from any renderer
    first.close()
    pool.close()


def test_the_sentinel_is_not_an_image_the_scene_gives(scene):
    """A real frame is never all RGB_SENTINEL or NaN, so the check cannot reject a good image."""
    m, d = scene
    pool = RendererPool(m)
    assert not (pool.rgb(d, "c", 30, 40) == RGB_SENTINEL).all() and pool.rerenders == 0
    assert np.isfinite(pool.depth(d, "c", 30, 40)).all() and pool.rerenders == 0
    pool.close()


def test_closing_the_plant_frees_the_environments_renderers():
    """SimPlant.close (the controller's close, the end of every evaluation trial) closes the MuJoCo renderers."""
    from vitac.runtime.control.plant import SimPlant

    plant = SimPlant("cable", seed=0, sim_config=sim_config_for(48, 48).model_copy(update={"engine": "mujoco"}))
    plant.read_frames()
    pool = plant.env.renderers
    assert pool._renderers and not pool.closed
    plant.close()
    assert pool.closed and not pool._renderers
    plant.close()

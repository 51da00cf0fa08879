"""``vitac bench tactile_optics``: the GelSight-like optical model's time per frame, and synthetic contact depth maps.

The depth maps are what the MuJoCo engine's pad camera sees (:mod:`vitac.runtime.sim.mujoco.tactile_optics`:
distance from the camera to the object along the optical axis [m], ``+inf`` where nothing is seen):

- :func:`cylinder_depth`: a 1D object (cable, shoelace, rope) of diameter ``d`` pressed
  ``delta`` into the gel, its axis through ``centre`` at ``angle``: at distance ``rho`` from
  the axis the surface is at ``D - delta + r - sqrt(r^2 - rho^2)`` (``r = d / 2``), optionally
  cut to a length (flat ends);
- :func:`hem_depth`: a 2D hem (towel, cloth): a fabric sheet of thickness ``t_s`` on one side
  of the hem line, the folded hem of thickness ``t_h > t_s`` and width ``w_h`` along it,
  with a flat top and rounded sides (``t_h sqrt(1 - (2 c / w_h)^4)`` at ``c`` across), the hem
  pressed ``delta`` into the gel;
- :func:`no_contact_depth`: an object hovering ``gap`` beyond the gel, partly out of view.

Timing: :meth:`GelSightRenderer.render` on a cable imprint, a hem imprint, a cable with a
shear field, and no contact, at 96, 160 and 480 px, OpenCV single-threaded (per core).
Targets: < 3 ms at 96 px, < 25 ms at 480 px. Accuracy: contact extraction
(:class:`~vitac.runtime.contact.ContactExtractor`, the rendered reference) on random crossing
cylinders at 480 px: position error [px] and angle error [deg] against the axis line.

``python -m vitac.runtime.benches.tactile_optics --figure docs/images/tactile-optics.png``
draws the documentation's picture (:func:`figure_panels`).
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np

from vitac.runtime.atomic_files import write_bytes_atomic
from vitac.runtime.bench import BenchOptions, BenchReport, summarise, time_calls
from vitac.runtime.benches.synthetic_tactile import band_centre_line_midpoint, wrap_axis_angle
from vitac.runtime.contact import ContactExtractor
from vitac.runtime.sim.mujoco.tactile_optics import GelSightOptics, GelSightRenderer

__all__ = ["run", "accuracy", "figure_panels", "save_figure", "crossing_cylinder", "cylinder_depth", "hem_depth", "no_contact_depth",
           "line_coordinates"]


def line_coordinates(shape: tuple[int, int], centre_px: tuple[float, float], angle_rad: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(along, across) [px] of every pixel centre w.r.t. the line through ``centre_px`` at ``angle_rad``
    (``across`` positive toward ``(-sin, cos)``: ``+v`` for a line along ``+u``)."""
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    du, dv = u - centre_px[0], v - centre_px[1]
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return du * c + dv * s, -du * s + dv * c


def cylinder_depth(shape: tuple[int, int], optics: GelSightOptics, centre_px: tuple[float, float], angle_rad: float,
                   diameter_m: float, press_m: float, length_m: float | None = None) -> np.ndarray:
    """Depth [m] float64 (H, W) of a cylinder pressed ``press_m`` into the gel (module docstring)."""
    pixel_m = optics.pad_width_m / shape[1]
    along, across = line_coordinates(shape, centre_px, angle_rad)
    r = diameter_m / 2.0
    rho = np.abs(across) * pixel_m
    axis = optics.gel_surface_distance_m - press_m + r
    depth = np.full(shape, np.inf)
    inside = rho < r
    if length_m is not None:
        inside &= np.abs(along) * pixel_m <= length_m / 2.0
    depth[inside] = axis - np.sqrt(r * r - rho[inside] ** 2)
    return depth


def hem_depth(shape: tuple[int, int], optics: GelSightOptics, centre_px: tuple[float, float], angle_rad: float,
              press_m: float, hem_width_m: float = 0.004, hem_thickness_m: float = 0.0016,
              sheet_thickness_m: float = 0.0006) -> np.ndarray:
    """Depth [m] float64 (H, W) of a hem along the line, the sheet on its ``+across`` side (module docstring)."""
    pixel_m = optics.pad_width_m / shape[1]
    _, across = line_coordinates(shape, centre_px, angle_rad)
    c = across * pixel_m
    hem = hem_thickness_m * np.sqrt(np.clip(1.0 - (2.0 * c / hem_width_m) ** 4, 0.0, 1.0))
    thick = np.where(c > 0, np.maximum(hem, sheet_thickness_m), hem)
    depth = optics.gel_surface_distance_m - press_m + hem_thickness_m - thick
    return np.where(thick > 0, depth, np.inf)


def no_contact_depth(shape: tuple[int, int], optics: GelSightOptics, gap_m: float = 0.0005) -> np.ndarray:
    """Depth [m] of a cylinder ``gap_m`` short of the gel across half the view, nothing elsewhere."""
    depth = cylinder_depth(shape, optics, (shape[1] / 2.0, shape[0] / 2.0), 0.3, 0.008, -gap_m)
    depth[:, : shape[1] // 4] = np.inf
    return depth


def _cases(size: int, optics: GelSightOptics) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
    shape = (size, size)
    cable = cylinder_depth(shape, optics, (0.55 * size, 0.45 * size), math.radians(20), 0.004, 0.0006)
    hem = hem_depth(shape, optics, (0.5 * size, 0.4 * size), math.radians(-10), 0.0006)
    shear = np.zeros(shape + (2,), np.float32)
    shear[..., 0] = 0.01 * size
    return {"none": (no_contact_depth(shape, optics), None), "cable": (cable, None), "hem": (hem, None),
            "cable_shear": (cable, shear)}


def crossing_cylinder(rng: np.random.Generator, size: int) -> tuple[tuple[float, float], float, float, float]:
    """A random cable across the pad: (centre [px], angle [rad], diameter [m], press [m]).

    The axis crosses two opposite sides of the image (within 35 deg of ``u`` or ``v``, the
    centre within 20 % of the image centre), where the extractor reports the midpoint of the
    centre line inside the image (:func:`band_centre_line_midpoint`) rather than a corner
    region's centroid; diameter 2-8 mm, pressed 0.3-1.0 mm.
    """
    while True:
        centre = (float(size * (0.5 + rng.uniform(-0.2, 0.2))), float(size * (0.5 + rng.uniform(-0.2, 0.2))))
        angle = float(wrap_axis_angle(rng.uniform(-math.radians(35), math.radians(35))
                                      + (math.pi / 2 if rng.uniform() < 0.5 else 0.0)))
        if _crosses_opposite_sides(size, centre, angle):
            return centre, angle, float(rng.uniform(0.002, 0.008)), float(rng.uniform(0.0003, 0.001))


def _crosses_opposite_sides(size: int, centre: tuple[float, float], angle: float) -> bool:
    """Whether the line enters and leaves the image through opposite sides, a quarter of a side from the corners."""
    d = np.array([math.cos(angle), math.sin(angle)])
    k = 0 if abs(d[0]) >= abs(d[1]) else 1            # it crosses the sides normal to axis k
    ends = [np.asarray(centre) + ((side - centre[k]) / d[k]) * d for side in (-0.5, size - 0.5)]
    return all(0.25 * size <= e[1 - k] <= 0.75 * size for e in ends)


def accuracy(n: int, size: int = 480, seed: int = 0, optics: GelSightOptics | None = None
             ) -> tuple[list[float], list[float], int]:
    """Extraction errors on ``n`` random crossing cylinders: (position [px], angle [deg], misses)."""
    optics = optics or GelSightOptics()
    rng = np.random.default_rng(seed)
    r = GelSightRenderer(optics, size, size)
    ex = ContactExtractor(reference=r.reference())
    pos, ang, missed = [], [], 0
    for k in range(n):
        centre, angle, diameter, press = crossing_cylinder(rng, size)
        c = ex.extract(r.render(cylinder_depth((size, size), optics, centre, angle, diameter, press), frame=k))
        if c is None:
            missed += 1
            continue
        tu, tv = band_centre_line_midpoint(size, centre, angle)
        pos.append(math.hypot(c.u - tu, c.v - tv))
        ang.append(abs(math.degrees(wrap_axis_angle(c.angle_rad - angle))))
    return pos, ang, missed


def run(options: BenchOptions) -> BenchReport:
    """Time per rendered frame at 96, 160 and 480 px, one OpenCV thread; extraction accuracy at 480 px."""
    optics = GelSightOptics()
    repeats = options.n(200, 20)
    report = BenchReport("tactile_optics", config={"repeats": repeats, "opencv_threads": 1,
                                                   "optics": optics.model_dump(exclude={"leds"})})
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for size in (96, 160, 480):
            renderer = GelSightRenderer(optics, size, size)
            for name, (depth, shear) in _cases(size, optics).items():
                samples = time_calls(lambda: renderer.render(depth, shear, 1), repeats, warmup=5)
                report.results.append(summarise(f"render_{name}_{size}", samples, "ms"))
        pos, ang, missed = accuracy(10 if options.quick else 60)
        report.results.append(summarise("extract_error_480", pos, "px", missed=missed))
        report.results.append(summarise("extract_angle_error_480", ang, "deg"))
    finally:
        cv2.setNumThreads(threads)
    return report


def figure_panels(size: int = 480, optics: GelSightOptics | None = None) -> list[tuple[str, np.ndarray]]:
    """(title, RGB image) of the reference, a cable imprint, a hem imprint, and the cable with shear."""
    optics = optics or GelSightOptics()
    r = GelSightRenderer(optics, size, size)
    cable = cylinder_depth((size, size), optics, (0.52 * size, 0.46 * size), math.radians(25), 0.004, 0.0007)
    hem = hem_depth((size, size), optics, (0.5 * size, 0.42 * size), math.radians(-8), 0.0007)
    touch = cv2.GaussianBlur((r.indentation(cable) > 0).astype(np.float32), (0, 0), 0.08 * size)
    touch /= max(float(touch.max()), 1e-9)
    shear = np.stack([0.025 * size * touch, -0.0125 * size * touch], axis=-1)   # dragged along +u, a little up
    return [("reference (no contact)", r.reference()), ("cable 4 mm, 0.7 mm deep", r.render(cable)),
            ("towel hem, 0.7 mm deep", r.render(hem)), ("cable + shear (markers move)", r.render(cable, shear))]


def save_figure(path: str | Path, size: int = 480) -> Path:
    """The panels side by side with titles, written atomically as PNG to ``path``."""
    tiles = []
    for title, img in figure_panels(size):
        tile = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        cv2.putText(tile, title, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2, cv2.LINE_AA)
        tiles.append(tile)
    ok, png = cv2.imencode(".png", np.hstack(tiles))
    if not ok:
        raise OSError(f"cannot encode {path} as PNG")
    return write_bytes_atomic(path, png.tobytes())


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figure", required=True, help="PNG file to write")
    parser.add_argument("--size", type=int, default=480, help="panel size [px]")
    args = parser.parse_args()
    print(save_figure(args.figure, args.size))

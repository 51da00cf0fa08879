"""The tactile contact as 2D line strips for the viewer: its fitted ellipse and major axis [px].

The contact extractor (paper section IV-B) fits an ellipse to the largest contact region; its
major axis is the object's direction on the gel. Rerun's ``Ellipses2D`` is axis-aligned, so
the rotated ellipse is drawn as a closed polyline:

    p(phi) = (u, v) + a/2 cos(phi) e_major + b/2 sin(phi) e_minor,   phi in [0, 2 pi]

with ``e_major = (cos theta, sin theta)``, ``e_minor = (-sin theta, cos theta)``, ``a``, ``b`` the
full axis lengths and ``theta`` the major-axis angle from ``+u`` towards ``+v`` (image pixels,
``u`` column, ``v`` row), as :func:`vitac.runtime.contact.draw_contact` draws it.
"""
from __future__ import annotations

import numpy as np

from vitac.runtime.contact import Contact

__all__ = ["ellipse_outline", "major_axis", "OUTLINE_POINTS"]

#: Points of the closed ellipse polyline (the first repeated at the end).
OUTLINE_POINTS = 48


def _axes(contact: Contact) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(contact.angle_rad), np.sin(contact.angle_rad)
    return np.array([c, s]), np.array([-s, c])


def ellipse_outline(contact: Contact, points: int = OUTLINE_POINTS) -> np.ndarray:
    """``(points + 1, 2)`` the closed outline of the contact ellipse in image pixels ``(u, v)`` [px]."""
    e_major, e_minor = _axes(contact)
    phi = np.linspace(0.0, 2.0 * np.pi, points + 1)[:, None]
    centre = np.array([contact.u, contact.v])
    return centre + 0.5 * contact.major_px * np.cos(phi) * e_major + 0.5 * contact.minor_px * np.sin(phi) * e_minor


def major_axis(contact: Contact) -> np.ndarray:
    """``(2, 2)`` the ends of the ellipse's major axis in image pixels ``(u, v)`` [px]."""
    e_major, _ = _axes(contact)
    centre = np.array([contact.u, contact.v])
    half = 0.5 * contact.major_px * e_major
    return np.stack([centre - half, centre + half])

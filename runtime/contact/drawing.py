"""Drawing a :class:`~vitac.runtime.contact.contact.Contact` on an image copy: ellipse, centre and axis (live views)."""
from __future__ import annotations

import math

import cv2
import numpy as np

from vitac.runtime.contact.contact import Contact
from vitac.runtime.contact.image_input import check_image

__all__ = ["draw_contact"]


def draw_contact(image: np.ndarray, contact: Contact | None, colour: tuple[int, int, int] = (255, 40, 40)) -> np.ndarray:
    """A copy of ``image`` (RGB uint8) with the contact's ellipse, centre and axis drawn (for live views)."""
    image = check_image("image", image)
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if contact is None:
        return out
    centre = (int(round(contact.u)), int(round(contact.v)))
    axes = (max(1, int(round(contact.major_px / 2))), max(1, int(round(contact.minor_px / 2))))
    thick = max(1, out.shape[1] // 240)
    cv2.ellipse(out, centre, axes, math.degrees(contact.angle_rad), 0, 360, colour, thick, cv2.LINE_AA)
    d = np.array([math.cos(contact.angle_rad), math.sin(contact.angle_rad)]) * contact.major_px / 2
    p0 = tuple(int(round(x)) for x in (contact.u - d[0], contact.v - d[1]))
    p1 = tuple(int(round(x)) for x in (contact.u + d[0], contact.v + d[1]))
    cv2.line(out, p0, p1, colour, thick, cv2.LINE_AA)
    cv2.circle(out, centre, 2 * thick + 1, colour, -1, cv2.LINE_AA)
    return out

"""Drawing a :class:`~vitac.runtime.contact.contact.Contact` on an image copy: ellipse, centre and axis, and
the object's free end when one is seen (live views)."""
from __future__ import annotations

import math

import cv2
import numpy as np

from vitac.runtime.contact.contact import Contact
from vitac.runtime.contact.free_end import FreeEnd
from vitac.runtime.contact.image_input import check_image

__all__ = ["draw_contact"]


def draw_contact(image: np.ndarray, contact: Contact | None, colour: tuple[int, int, int] = (255, 40, 40),
                 free_end: FreeEnd | None = None, end_colour: tuple[int, int, int] = (255, 220, 0)) -> np.ndarray:
    """A copy of ``image`` (RGB uint8) with the contact's ellipse, centre and axis drawn (for live views),
    and the free end, if given, as a bar across the band's end."""
    image = check_image("image", image)
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    thick = max(1, out.shape[1] // 240)
    if free_end is not None:
        du, dv = free_end.direction
        half = max(free_end.width_px, 4.0)
        p0 = tuple(int(round(x)) for x in (free_end.u - dv * half, free_end.v + du * half))
        p1 = tuple(int(round(x)) for x in (free_end.u + dv * half, free_end.v - du * half))
        cv2.line(out, p0, p1, end_colour, 2 * thick, cv2.LINE_AA)
    if contact is None:
        return out
    centre = (int(round(contact.u)), int(round(contact.v)))
    axes = (max(1, int(round(contact.major_px / 2))), max(1, int(round(contact.minor_px / 2))))
    cv2.ellipse(out, centre, axes, math.degrees(contact.angle_rad), 0, 360, colour, thick, cv2.LINE_AA)
    d = np.array([math.cos(contact.angle_rad), math.sin(contact.angle_rad)]) * contact.major_px / 2
    p0 = tuple(int(round(x)) for x in (contact.u - d[0], contact.v - d[1]))
    p1 = tuple(int(round(x)) for x in (contact.u + d[0], contact.v + d[1]))
    cv2.line(out, p0, p1, colour, thick, cv2.LINE_AA)
    cv2.circle(out, centre, 2 * thick + 1, colour, -1, cv2.LINE_AA)
    return out

"""Tactile contact extraction and the centre weight (paper section IV-C, "Local Center Loss").

The paper localises the contact point ``p_t^tac = (u, v)`` "via classical image
processing": grayscale conversion, thresholding and Gaussian filtering give a contact mask,
whose largest contour is fitted with an ellipse (preferred) or characterised by PCA. The
centre weight of eq. 4, ``w_t = exp(-||p_t^tac - c|| / ||c||)``, turns it into the
per-sample weight of the local centre loss (eq. 5).

Modules, one concept each:

- :mod:`~vitac.runtime.contact.config`: :class:`ContactConfig`, the pipeline's settings;
- :mod:`~vitac.runtime.contact.contact`: :class:`Contact`, one contact in image pixels [px];
- :mod:`~vitac.runtime.contact.extractor`: :class:`ContactExtractor`, the pipeline (its
  docstring describes every step and the measured accuracy and time);
- :mod:`~vitac.runtime.contact.background`: the gel estimated from the frame when no
  reference frame is set;
- :mod:`~vitac.runtime.contact.drift`: the sensor's brightness drift since the reference frame;
- :mod:`~vitac.runtime.contact.shape_fit`: ellipse, PCA or band centre line of one contour;
- :mod:`~vitac.runtime.contact.free_end`: :class:`FreeEnd`, the object's end inside the pad
  (the tactile stop cue);
- :mod:`~vitac.runtime.contact.image_input`: the input-image checks;
- :mod:`~vitac.runtime.contact.weight`: :func:`centre_weight` (eq. 4);
- :mod:`~vitac.runtime.contact.drawing`: :func:`draw_contact` (live views).
"""
from __future__ import annotations

from vitac.runtime.contact.config import ContactConfig
from vitac.runtime.contact.contact import Contact
from vitac.runtime.contact.drawing import draw_contact
from vitac.runtime.contact.extractor import ContactExtractor
from vitac.runtime.contact.free_end import FreeEnd, find_free_end
from vitac.runtime.contact.weight import centre_weight

__all__ = ["ContactConfig", "Contact", "ContactExtractor", "FreeEnd", "centre_weight", "draw_contact", "find_free_end"]

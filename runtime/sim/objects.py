"""Deformable-object presets of the simulator, mirroring the paper's objects (section V-A).

Seen (training) objects: a flat shoelace and a braided cable (1D), a face towel and a
microfibre cloth (2D, the hem is traced); unseen objects: a synthetic rope (1D) and a cotton
napkin (2D). Each preset gives the traced length, the cross-section, the finger friction,
the weight that makes 2D hems drift toward the finger opening, the colours of the top view
and the tactile texture.

Departure from the real objects, on purpose: the simulator traces a segment whose length
fits YuMi's reachable corridor in front of the robot (about 0.45 m of travel of the right
gripper). A real flat shoelace is 1.0-1.4 m long; the sim traces its last 0.40 m, with the
rest of the lace assumed beyond the holding gripper. Fabric widths and areal densities are
those of the real objects, so 2D weights (and hence drift) are realistic.

Figures (lengths [m], linear densities [kg/m]; "imprint" is the contact width on the gel,
less than a round object's diameter because only its indented part touches):

========  ====  ====  ==============================================  ====  ======
name      kind  L     cross-section (imprint width)                   mu    kg/m
========  ====  ====  ==============================================  ====  ======
shoelace  1d    0.40  flat 6 x 1.5 mm polyester lace (6 mm)            0.45  0.0025
cable     1d    0.38  round 4 mm braided textile cable (3.2 mm)        0.35  0.020
towel     2d    0.44  hem 6 mm, 4 mm thick; 0.30 m terry, 450 g/m^2    0.60  0.135
cloth     2d    0.34  hem 5 mm, 1.5 mm thick; 0.30 m, 250 g/m^2        0.50  0.075
rope      1d    0.36  round 6 mm twisted polypropylene (4.8 mm)        0.30  0.018
napkin    2d    0.30  hem 6 mm, 1 mm thick; 0.38 m cotton, 150 g/m^2   0.40  0.057
========  ====  ====  ==============================================  ====  ======

Each unseen object differs from every seen one in length (by at least 2 cm: the napkin's
0.30 m hem is shorter than any seen object, the rope's 0.36 m lies between them), colour,
tactile texture and friction (issue 17), so a completion head that measures distance
travelled rather than seeing the end is caught on both. Until session 12 the napkin was
0.38 m, the seen cable's length; results reported before then are for that napkin.

Imprints are at most 6 mm wide (120 px on the default 24 mm, 480 px pad) so the project's
contact extractor finds them without a reference frame (its grey top-hat background model
needs imprints narrower than about 0.7 of its 200 px square).
"""
from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import SimError

__all__ = ["ObjectPreset", "PRESETS", "SEEN_OBJECTS", "UNSEEN_OBJECTS", "get_preset", "TextureName"]

TextureName = Literal["flat_weave", "braid", "twist", "terry", "microfibre", "plain_weave"]

GRAVITY = 9.81


class ObjectPreset(ConfigModel):
    """One deformable object: geometry, friction, weight, colours and tactile texture.

    Attributes:
        name: preset name.
        kind: ``"1d"`` (linear object) or ``"2d"`` (the hem of a planar object).
        seen: whether the paper trains on it (``False``: the unseen test objects).
        description: the real object it mirrors.
        length_m: traced length ``L`` from the fixed point ``p_0`` to the free end in [m].
        width_m: width of the imprint on the gel in [m] (1D: the indented part of a round
            object, the flat width of a flat one; 2D: the hem band).
        thickness_m: thickness pinched between the fingers in [m]; a gripper opening wider
            than this (plus the world's clearance) drops the object.
        fabric_width_m: 2D only: extent of the fabric away from the hem in [m] (0 for 1D).
        friction: finger-object Coulomb friction coefficient [-].
        mass_per_length_kg_m: mass per metre of traced length in [kg/m] (2D: areal density
            times fabric width).
        colour_rgb: colour in the top view (RGB 0-255).
        tip_colour_rgb: colour of the free end (aglet, cable plug, towel corner).
        texture: tactile texture pattern.
        texture_period_m: spatial period of the texture along the object in [m].
        texture_contrast: relative brightness modulation of the texture [-] (0-1).
    """

    name: str
    kind: Literal["1d", "2d"]
    seen: bool
    description: str = ""
    length_m: float = Field(gt=0.05, le=0.6)
    width_m: float = Field(gt=0.0005, le=0.02)
    thickness_m: float = Field(gt=0.0002, le=0.02)
    fabric_width_m: float = Field(0.0, ge=0.0, le=1.0)
    friction: float = Field(gt=0.0, le=2.0)
    mass_per_length_kg_m: float = Field(gt=0.0, le=1.0)
    colour_rgb: tuple[int, int, int]
    tip_colour_rgb: tuple[int, int, int]
    texture: TextureName
    texture_period_m: float = Field(gt=0.0002, le=0.02)
    texture_contrast: float = Field(0.3, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _consistent(self) -> "ObjectPreset":
        if self.kind == "2d" and self.fabric_width_m <= 0:
            raise ValueError(f"2d preset {self.name!r} needs fabric_width_m > 0 (got {self.fabric_width_m})")
        if self.kind == "1d" and self.fabric_width_m != 0:
            raise ValueError(f"1d preset {self.name!r} must have fabric_width_m == 0 (got {self.fabric_width_m})")
        for field in ("colour_rgb", "tip_colour_rgb"):
            if any(not 0 <= c <= 255 for c in getattr(self, field)):
                raise ValueError(f"{field} must be RGB in 0..255 (got {getattr(self, field)})")
        return self

    @property
    def weight_per_length_n_m(self) -> float:
        """Weight per metre of traced length in [N/m]."""
        return self.mass_per_length_kg_m * GRAVITY


PRESETS: dict[str, ObjectPreset] = {p.name: p for p in (
    ObjectPreset(name="shoelace", kind="1d", seen=True, description="flat polyester shoelace, 6 mm wide",
                 length_m=0.40, width_m=0.006, thickness_m=0.0015, friction=0.45, mass_per_length_kg_m=0.0025,
                 colour_rgb=(235, 235, 230), tip_colour_rgb=(40, 40, 40), texture="flat_weave",
                 texture_period_m=0.0012, texture_contrast=0.30),
    ObjectPreset(name="cable", kind="1d", seen=True, description="braided textile cable, 4 mm diameter",
                 length_m=0.38, width_m=0.0032, thickness_m=0.004, friction=0.35, mass_per_length_kg_m=0.020,
                 colour_rgb=(200, 40, 40), tip_colour_rgb=(200, 200, 200), texture="braid",
                 texture_period_m=0.0016, texture_contrast=0.35),
    ObjectPreset(name="towel", kind="2d", seen=True, description="terry face towel hem, 30 cm fabric, 450 g/m^2",
                 length_m=0.44, width_m=0.006, thickness_m=0.004, fabric_width_m=0.30, friction=0.60,
                 mass_per_length_kg_m=0.135, colour_rgb=(70, 110, 200), tip_colour_rgb=(30, 60, 140),
                 texture="terry", texture_period_m=0.0020, texture_contrast=0.35),
    ObjectPreset(name="cloth", kind="2d", seen=True, description="microfibre cloth hem, 30 cm fabric, 250 g/m^2",
                 length_m=0.34, width_m=0.005, thickness_m=0.0015, fabric_width_m=0.30, friction=0.50,
                 mass_per_length_kg_m=0.075, colour_rgb=(240, 200, 40), tip_colour_rgb=(170, 130, 20),
                 texture="microfibre", texture_period_m=0.0008, texture_contrast=0.20),
    ObjectPreset(name="rope", kind="1d", seen=False, description="twisted synthetic rope, 6 mm diameter",
                 length_m=0.36, width_m=0.0048, thickness_m=0.006, friction=0.30, mass_per_length_kg_m=0.018,
                 colour_rgb=(60, 170, 80), tip_colour_rgb=(20, 80, 30), texture="twist",
                 texture_period_m=0.0040, texture_contrast=0.40),
    ObjectPreset(name="napkin", kind="2d", seen=False, description="cotton napkin hem, 30 cm, 38 cm fabric, 150 g/m^2",
                 length_m=0.30, width_m=0.006, thickness_m=0.001, fabric_width_m=0.38, friction=0.40,
                 mass_per_length_kg_m=0.057, colour_rgb=(230, 120, 150), tip_colour_rgb=(160, 60, 90),
                 texture="plain_weave", texture_period_m=0.0010, texture_contrast=0.25),
)}

SEEN_OBJECTS: tuple[str, ...] = ("shoelace", "cable", "towel", "cloth")
UNSEEN_OBJECTS: tuple[str, ...] = ("rope", "napkin")


def get_preset(name: str) -> ObjectPreset:
    """The preset called ``name``.

    Raises:
        SimError: unknown object name (the message lists the known ones).
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise SimError(f"unknown object preset {name!r}; expected one of {sorted(PRESETS)}") from None

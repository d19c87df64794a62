"""Wall friction: reserved for hopper recordings (a boundary condition, not a material law).

Friction between the bulk and the bin or hopper walls decides between mass and funnel flow and
the discharge rate (thesis ch. 3-4), but it acts on the wall contact of a structure, so no
element-test recording can show it and it has no constitutive implementation: it is listed in
:data:`~constitutive.extensions.MECHANISMS` (``applies_to = ("hopper",)``, ``implemented =
False``) so that the diagnosis can name it as a candidate for hopper recordings, and its
parameter is declared like the others. :func:`~constitutive.extensions.extend` refuses it.
"""

from __future__ import annotations

import dataclasses

from ..base import check_bounds
from .common import ExtendedModel, Mechanism, param


@dataclasses.dataclass(frozen=True)
class WallFrictionParameters:
    phi_w: float = param(0.0, 90.0, lo_open=False, default=0.0, switch_off=0.0, unit="deg",
                         doc="wall friction angle (bulk on the wall material)", fit_lo=0.0,
                         fit_hi=45.0)

    def __post_init__(self):
        check_bounds(self, "extension wall_friction")


class WallFriction(ExtendedModel):
    """Placeholder entry: a hopper boundary condition (module docstring)."""

    mechanism = "wall_friction"
    Parameters = WallFrictionParameters
    applies_to = ("hopper",)
    description = ("wall friction (friction of the bulk on the hopper or bin walls; hopper "
                   "recordings only)")
    implemented = False

    def __init__(self, base, params=None, **values):
        raise NotImplementedError(
            "wall_friction is a boundary condition of hopper simulations (the wall contact), "
            "not a constitutive extension; it is listed for the diagnosis of hopper recordings")


#: what the diagnosis and its benchmark know of this mechanism (:mod:`constitutive.extensions`)
MECHANISM = Mechanism(model=WallFriction, order=60)

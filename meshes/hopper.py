"""Wedge hopper with a vertical bin above it (thesis sec. 2.5.1, 3.2.2-3.2.3; Fig. 2.11a, 3.2c).

Geometry, plane strain, (x, y) in metres, gravity along -y::

           bin_left |<------ bin_width ------>| bin_right          y = bin_top
                    |   free_surface (flat)   |                    y = fill_height
                    |                         |
                    +                         +                    y = bin_bottom
           wall_left \\                       / wall_right
                      \\   mu |              /
                       +------+-------------+                      y = outlet_height
                              outlet (= gate, width W)
                              .  y = 0: hopper tip (the wall lines meet)

Interpretation of the rig (documented choices):

- ``mu`` (``half_angle_deg``) is measured from the vertical; 90 deg is a flat-bottomed silo with
  the outlet centred in the floor (the "walls" are then the two floor pieces).
- The hopper walls of the INL rig *slide along their own lines* to set the outlet width (sec.
  3.2.2: "the length of the wall is adjustable by sliding"), so the wall lines always meet at the
  same tip, y = 0, and the junction with the bin is at ``bin_bottom = bin_width / (2 tan mu)``
  whatever W is. The outlet sits at ``outlet_height = W / (2 tan mu)`` above the tip.
- The fill height is measured vertically from the tip, as sec. 2.5.1 says ("0.68 m, measured
  vertically from the tip of the hopper to the top surface"), because the rig is charged with the
  walls closed (W = 0, the outlet then at the tip).
- ``wall_length`` is the length of the sliding wall plate (0.6 m in sec. 2.5.1). The wetted part
  of the wall, from the outlet edge to the bin, is ``(bin_width - W) / (2 sin mu)``; a plate
  shorter than that would leave a gap below the bin and is rejected. A longer plate reaches past
  the bin junction (behind the bin wall); its wall segment is returned at full length. Default:
  exactly the wetted length. (With the thesis numbers, mu = 30 deg, W = 60 mm: wetted 0.54 m,
  plate 0.6 m; mu = 24.4 deg needs 0.656 m, so the chapter 3 rig cannot have had 0.6 m plates.)
- The outlet is closed by a gate until the solver opens it: its facets are tagged ``outlet`` and
  ``names["gate"]`` is the same tag.
"""

from __future__ import annotations

import math

import numpy as np

from . import tags as T
from .errors import GeometryError, check_positive, check_real
from .remesh import mesh_polygon
from .trimesh import Refinement, TriMesh, Wall

#: Fill height of thesis chapter 2 [m], measured from the hopper tip (sec. 2.5.1).
THESIS_FILL_HEIGHT = 0.68


def _cot(mu: float) -> float:
    """cot(mu) with the flat-bottom case exact (mu = 90 deg gives 0, not 6e-17)."""
    return 0.0 if mu == 90.0 else math.cos(math.radians(mu)) / math.sin(math.radians(mu))


def hopper_area(
    half_angle_deg: float, outlet_width: float, bin_width: float, fill_height: float
) -> float:
    """Cross-section area [m^2] of the full hopper filled to ``fill_height`` above the tip.

    A trapezoid from the outlet to ``min(fill_height, bin_bottom)`` plus a rectangle of width
    ``bin_width`` above the bin bottom. No argument checks (see :func:`hopper`).
    """
    cot = _cot(half_angle_deg)
    y0, yb = 0.5 * outlet_width * cot, 0.5 * bin_width * cot
    top_h = min(fill_height, yb)
    width_at = outlet_width if cot == 0.0 else 2.0 * top_h / cot
    area = 0.5 * (outlet_width + width_at) * max(top_h - y0, 0.0)
    return area + bin_width * max(fill_height - yb, 0.0)


def _fill_height_for_area(mu: float, w: float, b: float, area: float) -> float:
    """Inverse of :func:`hopper_area` in ``fill_height`` (full cross-section)."""
    cot = _cot(mu)
    y0, yb = 0.5 * w * cot, 0.5 * b * cot
    a_hop = hopper_area(mu, w, b, yb)
    if area >= a_hop:
        return yb + (area - a_hop) / b
    # Hopper part: area = W d + d^2 tan(mu) with d = y - y0; the stable root of the quadratic.
    tan = 1.0 / cot
    d = 2.0 * area / (w + math.sqrt(w * w + 4.0 * tan * area))
    return y0 + d


def hopper(
    half_angle_deg: float,
    outlet_width: float,
    bin_width: float = 0.6,
    wall_length: float | None = None,
    bin_height: float = 0.6,
    fill_height: float | None = None,
    fill_mass: float | None = None,
    bulk_density: float | None = None,
    axial_length: float = 0.4,
    h: float = 0.015,
    refine_outlet: float = 0.5,
    refine_radius: float | None = None,
    half: bool = False,
) -> TriMesh:
    """Mesh the material in a wedge hopper with a bin, filled flat to a height or a mass.

    Parameters
    ----------
    half_angle_deg : float
        Hopper half-angle mu [deg] from the vertical, in (0, 90]; 90 is a flat-bottomed silo.
    outlet_width : float
        Outlet width W [m], ``0 < W < bin_width``.
    bin_width : float
        Inner width of the bin [m] (0.6 m on the rig).
    wall_length : float, optional
        Length [m] of the sliding hopper-wall plate, at least the wetted length
        ``(bin_width - W) / (2 sin mu)`` (default: exactly that). See the module notes.
    bin_height : float
        Height of the vertical bin walls [m] above the bin bottom (0.6 m on the rig).
    fill_height : float, optional
        Height [m] of the flat free surface above the hopper tip (y = 0), in
        ``(outlet_height, bin_top]``. Default, if ``fill_mass`` is not given either: 0.68 m
        (thesis chapter 2), or the bin top if that is lower (e.g. a flat-bottomed silo).
    fill_mass : float, optional
        Instead of ``fill_height``: total mass [kg] of material in the rig of depth
        ``axial_length`` (chapter 3 used a fixed M of about 28-30 kg). Pass
        ``axial_length=1.0`` for a mass per metre of depth [kg/m]. Needs ``bulk_density``.
        With ``half=True`` it is still the mass of the whole rig.
    bulk_density : float, optional
        Bulk density [kg/m^3] used to turn ``fill_mass`` into a fill height.
    axial_length : float
        Depth of the rig perpendicular to the section [m] (0.4 m, sec. 2.5.1).
    h : float
        Target element size [m] (15 mm in the thesis' CEL model, sec. 3.2.3).
    refine_outlet : float
        Element size at the outlet as a fraction of ``h``, in (0, 1]; 1 switches it off.
        The refinement is attached to the outlet line in space (the mesh's ``refine``, the
        remesher's default), so it holds through the discharge.
    refine_radius : float, optional
        Distance from the outlet [m] over which the size grows back to ``h``; default
        ``max(2 W, 5 h)``.
    half : bool
        Mesh only the right half (x >= 0) with a ``symmetry`` line at x = 0.

    Returns
    -------
    TriMesh
        Groups: ``material``; facets ``outlet`` (alias ``gate``), ``wall_left``, ``wall_right``,
        ``bin_left``, ``bin_right`` (when filled above the bin bottom), ``free_surface``, and
        ``symmetry`` for ``half=True`` (then no ``*_left``). ``walls``: ``wall_left``,
        ``wall_right`` (the sliding plates), ``bin_left``, ``bin_right`` (full bin height),
        ``outlet`` and ``gate`` (the same segment), left-hand ones omitted for ``half=True``.
        ``params``: the resolved numbers (``outlet_height``, ``bin_bottom``, ``bin_top``,
        ``fill_height``, ``wall_length``, ``wall_wetted_length``, ``area``, and ``fill_mass``
        when a bulk density is known).

    Raises
    ------
    GeometryError
        Naming the offending argument, e.g. a half angle outside (0, 90], an outlet as wide as
        the bin, a fill at or below the outlet, or both ``fill_height`` and ``fill_mass``.
    """
    mu = check_real("half_angle_deg", half_angle_deg, 0.0, 90.0, hi_open=False)
    b = check_positive("bin_width", bin_width)
    w = check_positive("outlet_width", outlet_width, b, hi_text=f"bin_width={b:g}")
    hb = check_positive("bin_height", bin_height)
    h = check_positive("h", h)
    r_out = check_real("refine_outlet", refine_outlet, 0.0, 1.0, hi_open=False)
    axial = check_positive("axial_length", axial_length)
    radius = (
        max(2.0 * w, 5.0 * h)
        if refine_radius is None
        else check_positive("refine_radius", refine_radius)
    )
    half = bool(half)

    cot = _cot(mu)
    y0, yb = 0.5 * w * cot, 0.5 * b * cot
    top = yb + hb
    sin = math.sin(math.radians(mu))
    wetted = 0.5 * (b - w) / sin
    if wall_length is None:
        plate = wetted
    else:
        plate = check_real(
            "wall_length",
            wall_length,
            wetted,
            math.inf,
            lo_open=False,
            lo_text=f"(bin_width - outlet_width)/(2 sin mu)={wetted:.6g}",
        )

    rho = None if bulk_density is None else check_positive("bulk_density", bulk_density)
    if fill_mass is not None and fill_height is not None:
        raise GeometryError("fill_mass", fill_mass, "only one of fill_height and fill_mass")
    if fill_mass is not None:
        if rho is None:
            raise GeometryError("bulk_density", None, "a positive density [kg/m^3] with fill_mass")
        full_mass = rho * axial * hopper_area(mu, w, b, top)
        mass = check_positive(
            "fill_mass", fill_mass, full_mass, hi_text=f"{full_mass:.6g} kg (bin full)"
        )
        yf = _fill_height_for_area(mu, w, b, mass / (rho * axial))
        yf = min(max(yf, y0), top)
    else:
        yf = check_real(
            "fill_height",
            min(THESIS_FILL_HEIGHT, top) if fill_height is None else fill_height,
            y0,
            top,
            hi_open=False,
            lo_text=f"outlet_height={y0:.6g} (above the hopper tip)",
            hi_text=f"bin_top={top:.6g}",
        )
    eps = 1e-12 * max(top, b)
    in_bin = yf > yb + eps

    # Boundary polygon, counter-clockwise, one tag name per side.
    x_fill = b / 2 if in_bin else w / 2 + (yf - y0) * (0.0 if cot == 0.0 else 1.0 / cot)
    right = [(w / 2, y0)] + ([(b / 2, yb), (b / 2, yf)] if in_bin else [(x_fill, yf)])
    right_sides = ["outlet", "wall_right"] + (["bin_right"] if in_bin else [])
    if half:
        verts = [(0.0, y0)] + right + [(0.0, yf)]
        sides = right_sides + ["free_surface", "symmetry"]
    else:
        left = [(-x, y) for x, y in reversed(right)]
        verts = [(-w / 2, y0)] + right + left[:-1]
        sides = right_sides + ["free_surface"] + (["bin_left"] if in_bin else []) + ["wall_left"]
    names = T.names_for(*sides, aliases={"gate": "outlet"})
    facet_tags = np.array([T.FACET_TAGS[s] for s in sides])

    dx, dy = plate * sin, (0.0 if cot == 0.0 else plate * math.cos(math.radians(mu)))
    x_out = 0.0 if half else -w / 2
    walls = {
        "wall_right": Wall((w / 2, y0), (w / 2 + dx, y0 + dy)),
        "bin_right": Wall((b / 2, yb), (b / 2, top)),
        "outlet": Wall((x_out, y0), (w / 2, y0)),
        "gate": Wall((x_out, y0), (w / 2, y0)),
    }
    if not half:
        walls["wall_left"] = Wall((-w / 2 - dx, y0 + dy), (-w / 2, y0))
        walls["bin_left"] = Wall((-b / 2, top), (-b / 2, yb))

    area_full = hopper_area(mu, w, b, yf)
    params = {
        "half_angle_deg": mu,
        "outlet_width": w,
        "bin_width": b,
        "bin_height": hb,
        "outlet_height": y0,
        "bin_bottom": yb,
        "bin_top": top,
        "fill_height": yf,
        "wall_length": plate,
        "wall_wetted_length": wetted,
        "axial_length": axial,
        "area": area_full / 2 if half else area_full,
        "area_full": area_full,
        "half": float(half),
        "h": h,
    }
    if rho is not None:
        params["bulk_density"] = rho
        params["fill_mass"] = rho * axial * area_full
    # the outlet line in space, not the outlet's facets: those belong to the material that
    # leaves first, and a remesh after the gate opened would no longer refine the outlet
    refine = (
        ()
        if r_out == 1.0
        else (Refinement.along((x_out, y0), (w / 2, y0), r_out * h, radius),)
    )
    return mesh_polygon(
        [np.array(verts, dtype=float)],
        [facet_tags],
        h,
        names,
        refine=refine,
        walls=walls,
        params=params,
    )

"""Shape families: procedural CAD-like parts with an exact ground truth.

Each family is a list of named, deterministic mesh builders (no randomness;
each builds in well under 2 s). Solids are made with manifold3d's CSG
(:class:`manifold3d.Manifold`), so every part is a closed, valid triangle
mesh; every mesh is centred on its bounding box and scaled to a unit
bounding-box diagonal, the frame of the whole benchmark (``cases.py``).
Dimensions below are chosen so the raw part has a diagonal close to 1, so the
stated sizes (fillet radii, wall thicknesses) are close to fractions of the
diagonal; :data:`FILLET_RADII` records the radii after normalisation.

Circular features use 128 segments (small holes 48): neighbouring cylinder
facets then meet at about 3 degrees (7.5 for a 48-gon), well below the
30-degree sharp-edge rule, so ``metrics.sharp_edge_segments`` keeps only the
real creases (rims, steps, slot edges), not the facets of a cylinder.

``python -m benchmarks.quality.families`` runs the benchmark on these parts
(:mod:`benchmarks.quality.family_bench`, tables by
:mod:`benchmarks.quality.family_report`, FAMILIES.md); cases are named
``fam:<shape>[:<noise%>:<outlier%>:<points>]`` (``cases.build_case``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import cache
from types import ModuleType
from typing import Any

import numpy as np
import trimesh

from .metrics import sharp_edge_segments

#: Segments of a full circle for bores, bosses, tubes and fillets.
SEGMENTS = 128
#: Segments of the small holes of the thin family.
SMALL_SEGMENTS = 48
#: The real scans of the ``real`` family (no ground truth; ``cases.make_real``).
REAL_SCANS = ("anchor", "leg")

#: A ``manifold3d.Manifold``: manifold3d ships no type information.
Solid = Any
Vec3 = tuple[float, float, float]


def _manifold() -> ModuleType:
    import manifold3d

    return manifold3d


def to_trimesh(solid: Solid) -> trimesh.Trimesh:
    """A manifold3d solid as a trimesh, normalised (see :func:`normalised`)."""
    mesh = solid.to_mesh()
    return normalised(
        trimesh.Trimesh(vertices=np.asarray(mesh.vert_properties)[:, :3], faces=np.asarray(mesh.tri_verts))
    )


def normalised(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` centred on its bounding box and scaled to a unit diagonal."""
    lo, hi = mesh.bounds
    mesh.apply_translation(-(lo + hi) / 2)
    mesh.apply_scale(1.0 / float(np.linalg.norm(hi - lo)))
    return mesh


def rounded_polygon(
    corners: Sequence[tuple[float, float]], radii: Sequence[float], segments: int = SEGMENTS
) -> np.ndarray:
    """A closed 2D contour through ``corners`` (counter-clockwise) with each
    corner replaced by a circular arc of its radius (0 keeps it sharp).

    Works for convex and concave corners alike: the arc is tangent to both
    edges, so the extruded part has a tangent-continuous fillet there.
    """
    pts = np.asarray(corners, dtype=np.float64)
    out: list[np.ndarray] = []
    n = len(pts)
    for i, (p, r) in enumerate(zip(pts, radii, strict=True)):
        if r <= 0:
            out.append(p[None])
            continue
        u = pts[i - 1] - p
        v = pts[(i + 1) % n] - p
        u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
        half = np.arccos(np.clip(u @ v, -1.0, 1.0)) / 2
        bis = (u + v) / np.linalg.norm(u + v)
        centre = p + bis * r / np.sin(half)
        a, b = p + u * r / np.tan(half) - centre, p + v * r / np.tan(half) - centre
        t0, t1 = np.arctan2(a[1], a[0]), np.arctan2(b[1], b[0])
        turn = np.pi - 2 * half  # how far the tangent turns along the arc
        sweep = (t1 - t0 + np.pi) % (2 * np.pi) - np.pi  # the short way round
        steps = max(2, int(np.ceil(segments * turn / (2 * np.pi))))
        t = t0 + sweep * np.linspace(0.0, 1.0, steps + 1)
        out.append(centre + r * np.stack([np.cos(t), np.sin(t)], axis=1))
    return np.vstack(out)


def _box(size: Vec3, centre: Vec3 = (0.0, 0.0, 0.0)) -> Solid:
    return _manifold().Manifold.cube(tuple(size), True).translate(tuple(centre))


def _cyl(radius: float, height: float, centre: Vec3 = (0.0, 0.0, 0.0), segments: int = SEGMENTS) -> Solid:
    """A cylinder along z centred on ``centre``."""
    return _manifold().Manifold.cylinder(height, radius, -1.0, segments, True).translate(tuple(centre))


def _prism(contour: np.ndarray, height: float) -> Solid:
    """A 2D contour extruded along z, centred on z = 0."""
    mf = _manifold()
    return mf.CrossSection([contour]).extrude(height).translate((0.0, 0.0, -height / 2))


# ------------------------------------------------------------------ planar
def hex_prism() -> trimesh.Trimesh:
    """A hexagonal prism: 120-degree vertical creases, 90-degree rims."""
    t = np.radians(np.arange(6) * 60.0)
    return to_trimesh(_prism(0.3 * np.stack([np.cos(t), np.sin(t)], axis=1), 0.7))


def stepped_block() -> trimesh.Trimesh:
    """Three steps of a staircase: convex and concave 90-degree creases."""
    steps = [_box((0.75 - 0.25 * i, 0.4, 0.1), (0.125 * i, 0.0, 0.05 + 0.1 * i)) for i in range(3)]
    return to_trimesh(steps[0] + steps[1] + steps[2])


def chamfered_block() -> trimesh.Trimesh:
    """A block with 45-degree chamfers on its four vertical edges and two top edges
    (so creases of 135 degrees meet 90-degree ones at the corners)."""
    c = 0.06
    w, d = 0.35, 0.225  # half sizes in x, y
    outline = [(w - c, -d), (w, -d + c), (w, d - c), (w - c, d), (-w + c, d), (-w, d - c), (-w, -d + c), (-w + c, -d)]
    solid = _prism(np.array(outline), 0.35)
    h = 0.175
    # keep y + z <= d + h - c and -y + z <= d + h - c: the two top long edges chamfered
    for sy in (1.0, -1.0):
        normal = np.array([0.0, -sy, -1.0]) / np.sqrt(2)
        solid = solid.trim_by_plane(tuple(normal), -(d + h - c) / np.sqrt(2))
    return to_trimesh(solid)


# ---------------------------------------------------------------- machined
def counterbore_plate() -> trimesh.Trimesh:
    """A plate with a through bore and a counterbored bore (concave step, two rims)."""
    t = 0.12
    solid = _box((0.8, 0.55, t))
    solid = solid - _cyl(0.06, 2 * t, (-0.18, 0.0, 0.0))
    solid = solid - _cyl(0.05, 2 * t, (0.18, 0.0, 0.0))
    solid = solid - _cyl(0.09, 0.05, (0.18, 0.0, t / 2 - 0.025 + 0.0005))
    return to_trimesh(solid)


def flange() -> trimesh.Trimesh:
    """A disc with a central bore and a circle of six bolt holes."""
    h = 0.1
    solid = _cyl(0.45, h) - _cyl(0.13, 2 * h)
    for a in np.radians(np.arange(6) * 60.0 + 30.0):
        solid = solid - _cyl(0.03, 2 * h, (0.31 * np.cos(a), 0.31 * np.sin(a), 0.0), 64)
    return to_trimesh(solid)


def slot_block() -> trimesh.Trimesh:
    """A block with a slot across its top, two bores and a round boss: cylinders
    meeting planes in convex (boss top, bore rims) and concave (boss foot,
    slot floor) creases."""
    solid = _box((0.8, 0.45, 0.25))
    solid = solid - _box((0.12, 0.6, 0.1), (0.05, 0.0, 0.125 - 0.05 + 0.0005))
    for y in (-0.11, 0.11):
        solid = solid - _cyl(0.05, 0.5, (-0.25, y, 0.0))
    solid = solid + _cyl(0.08, 0.1, (0.28, 0.0, 0.125 + 0.05 - 0.0005))
    return to_trimesh(solid)


# ---------------------------------------------------------------- filleted
def rounded_plate() -> trimesh.Trimesh:
    """A plate whose four vertical edges are rounded (r = 0.02), top and bottom
    rims sharp, with a central bore."""
    r = 0.02
    w, d = 0.4, 0.275
    outline = rounded_polygon([(-w, -d), (w, -d), (w, d), (-w, d)], [r] * 4)
    return to_trimesh(_prism(outline, 0.1) - _cyl(0.08, 0.3))


def l_bracket() -> trimesh.Trimesh:
    """An L-bracket: inner fillet r = 0.03, outer corner r = 0.01, sharp side
    faces, and a bore through the horizontal leg."""
    t = 0.08
    corners = [(0.0, 0.0), (0.7, 0.0), (0.7, t), (t, t), (t, 0.5), (0.0, 0.5)]
    radii = [0.01, 0.0, 0.0, 0.03, 0.0, 0.0]
    solid = _prism(rounded_polygon(corners, radii), 0.4)  # L in x-y, width along z
    bore = _cyl(0.06, 0.4, (0.0, 0.0, 0.0)).rotate((90.0, 0.0, 0.0)).translate((0.42, t / 2, 0.0))
    return to_trimesh(solid - bore)


def rounded_box_slot() -> trimesh.Trimesh:
    """A box with every edge rounded at r = 0.05 (the hull of eight spheres) and
    a sharp-edged slot cut through it."""
    mf = _manifold()
    r = 0.05
    half = np.array([0.35, 0.25, 0.15]) - r
    spheres = [
        mf.Manifold.sphere(r, SEGMENTS).translate(tuple(half * np.array(s)))
        for s in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    ]
    solid = mf.Manifold.batch_hull(spheres)
    return to_trimesh(solid - _box((0.1, 0.8, 0.12), (0.0, 0.0, 0.15 - 0.06 + 0.0005)))


#: Fillet radii of the filleted family, in the unit-diagonal frame (after normalisation).
FILLET_RADII: dict[str, tuple[float, ...]] = {
    "rounded_plate": (0.02 / float(np.linalg.norm([0.8, 0.55, 0.1])),),
    "l_bracket": (
        0.01 / float(np.linalg.norm([0.7, 0.5, 0.4])),
        0.03 / float(np.linalg.norm([0.7, 0.5, 0.4])),
    ),
    "rounded_box_slot": (0.05 / float(np.linalg.norm([0.7, 0.5, 0.3])),),
}


# -------------------------------------------------------------------- thin
def ribbed_box() -> trimesh.Trimesh:
    """A base with two thin ribs standing on it (0.02 and 0.01 thick)."""
    solid = _box((0.8, 0.5, 0.15))
    for x, thick in ((-0.15, 0.02), (0.15, 0.01)):
        solid = solid + _box((thick, 0.45, 0.3), (x, 0.0, 0.075 + 0.15 - 0.0005))
    return to_trimesh(solid)


def perforated_plate() -> trimesh.Trimesh:
    """A 0.05-thick plate with 15 small holes, diameters 0.012 and 0.02 alternating."""
    solid = _box((0.8, 0.55, 0.05))
    for i, x in enumerate(np.linspace(-0.3, 0.3, 5)):
        for j, y in enumerate(np.linspace(-0.18, 0.18, 3)):
            d = 0.012 if (i + j) % 2 == 0 else 0.02
            solid = solid - _cyl(d / 2, 0.2, (x, y, 0.0), SMALL_SEGMENTS)
    return to_trimesh(solid)


def thin_tube() -> trimesh.Trimesh:
    """A tube with a 0.015 wall (outer radius 0.22, height 0.8)."""
    return to_trimesh(_cyl(0.22, 0.8) - _cyl(0.205, 0.9))


# ------------------------------------------------------------------ smooth
def torus() -> trimesh.Trimesh:
    return normalised(trimesh.creation.torus(0.35, 0.12, major_sections=160, minor_sections=64))


def blob() -> trimesh.Trimesh:
    """A subdivided icosphere displaced radially by low-frequency sines."""
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    v = mesh.vertices
    x, y, z = v.T
    scale = 1.0 + 0.15 * np.sin(2 * x) * np.sin(3 * y) + 0.1 * np.cos(2 * z + x) + 0.08 * np.sin(3 * z)
    mesh = trimesh.Trimesh(vertices=v * scale[:, None] * np.array([1.0, 0.8, 0.65]), faces=mesh.faces)
    return normalised(mesh)


def capsule() -> trimesh.Trimesh:
    return normalised(trimesh.creation.capsule(height=0.6, radius=0.18, count=[64, 64]))


#: family -> shape name -> builder; the real scans have no mesh (builder ``None``, see :func:`family_shapes`).
_FAMILIES: dict[str, tuple[Callable[[], trimesh.Trimesh], ...]] = {
    "planar": (hex_prism, stepped_block, chamfered_block),
    "machined": (counterbore_plate, flange, slot_block),
    "filleted": (rounded_plate, l_bracket, rounded_box_slot),
    "thin": (ribbed_box, perforated_plate, thin_tube),
    "smooth": (torus, blob, capsule),
}


def family_shapes(include_real: bool = True) -> dict[str, dict[str, Callable[[], trimesh.Trimesh] | None]]:
    """family -> shape name -> builder, in report order.

    The ``real`` family lists the real scans :data:`REAL_SCANS` with ``None``
    for a builder: they have no ground-truth mesh and are built as the
    existing cases of the same name (``cases.make_real``).
    """
    fams: dict[str, dict[str, Callable[[], trimesh.Trimesh] | None]] = {
        fam: {fn.__name__: fn for fn in fns} for fam, fns in _FAMILIES.items()
    }
    if include_real:
        fams["real"] = dict.fromkeys(REAL_SCANS)
    return fams


def family_of(shape: str) -> str:
    """The family a shape belongs to; KeyError for an unknown shape."""
    for fam, shapes in family_shapes().items():
        if shape in shapes:
            return fam
    raise KeyError(shape)


def build_shape(shape: str) -> trimesh.Trimesh:
    """The normalised mesh of a synthetic shape."""
    builder = family_shapes(include_real=False)[family_of(shape)][shape]
    assert builder is not None
    return builder()


@cache
def has_creases(shape: str) -> bool:
    """Whether a synthetic shape has any edge sharper than the truth's 30-degree
    rule (``evaluate.EDGE_ANGLE_DEG``): the smooth family's have none, so every
    edge-like point on them is a false one."""
    return len(sharp_edge_segments(build_shape(shape), 30.0)) > 0


if __name__ == "__main__":  # python -m benchmarks.quality.families: the runner lives in family_bench
    from benchmarks.quality.family_bench import main

    raise SystemExit(main())

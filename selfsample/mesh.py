"""A surface from a consolidated cloud: the job's optional mesh.

Both reconstructions are CGAL's (already the post-filter's dependency, so no
second native library):

* ``advancing_front`` interpolates the points: every vertex is an output
  point and the faces join neighbours, so the creases the network and the
  post-filter made stay where they are. It needs no normals. Where the cloud
  is thinner than its neighbourhood it can leave a hole, so the mesh need not
  be watertight.
* ``alpha_wrap`` shrink-wraps the points from outside with a ball of radius
  ``alpha`` and keeps the surface ``offset`` away from them: always
  watertight and manifold, at the price of edges rounded to about ``alpha``
  and a surface an offset outside the points.

Which one a job gets by default is measured on the shape families
(``python -m benchmarks.quality.mesh``: docs/figures.md).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from selfsample.io.atomic import atomic_write
from selfsample.params import MeshMethod

#: alpha_wrap's ball radius and offset, in mean point spacings: a ball much
#: larger than the spacing bridges bores and slots; a smaller one falls through.
WRAP_ALPHA_SPACINGS = 4.0
WRAP_OFFSET_SPACINGS = 0.5
#: The 8th neighbour of a point spread at random over a surface lies about
#: 3.2 mean spacings away; a fraction of it is the spacing of a clumped cloud.
CLUMP_SPACING_PER_8TH = 0.3


def reconstruct(points: np.ndarray, method: MeshMethod) -> trimesh.Trimesh:
    """A triangle mesh over ``points`` (N, 3), in their coordinates and units."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if len(pts) < 4:
        raise ValueError(f"a mesh needs at least 4 points, not {len(pts)}")
    if method not in ("advancing_front", "alpha_wrap"):
        raise ValueError(f"unknown mesh method {method!r}")
    # CGAL hands the mesh over as text with six significant digits: in a
    # scanner's own coordinates (metres from a site origin) that would be
    # millimetres off, so it works in a unit frame around the cloud.
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    scale = max(float(np.ptp(pts, axis=0).max()), 1e-300)
    local = (pts - centre) / scale
    if method == "advancing_front":
        mesh = _advancing_front(local)
        # its vertices are the points themselves: take them exactly
        mesh.vertices = pts[cKDTree(local).query(mesh.vertices)[1]]
        return mesh
    mesh = _alpha_wrap(local)
    mesh.vertices = mesh.vertices * scale + centre
    return mesh


def _advancing_front(pts: np.ndarray) -> trimesh.Trimesh:
    from CGAL.CGAL_Advancing_front_surface_reconstruction import advancing_front_surface_reconstruction
    from CGAL.CGAL_Point_set_3 import Point_set_3
    from CGAL.CGAL_Polyhedron_3 import Polyhedron_3

    point_set = Point_set_3()
    point_set.insert_range(pts.ravel())
    polyhedron = Polyhedron_3()
    advancing_front_surface_reconstruction(point_set, polyhedron)
    return _from_polyhedron(polyhedron)


def _alpha_wrap(pts: np.ndarray) -> trimesh.Trimesh:
    from CGAL.CGAL_Alpha_wrap_3 import Point_3_Vector, alpha_wrap_3
    from CGAL.CGAL_Kernel import Point_3
    from CGAL.CGAL_Polyhedron_3 import Polyhedron_3

    spacing = _wrap_spacing(pts)
    vector = Point_3_Vector()
    vector.reserve(len(pts))
    for x, y, z in pts.tolist():
        vector.append(Point_3(x, y, z))
    polyhedron = Polyhedron_3()
    alpha_wrap_3(vector, WRAP_ALPHA_SPACINGS * spacing, WRAP_OFFSET_SPACINGS * spacing, polyhedron)
    return _from_polyhedron(polyhedron)


def _wrap_spacing(pts: np.ndarray) -> float:
    """The surface's spacing, also where the points come in clumps.

    A network trained for a few iterations places its points in near
    duplicates of the input's; their nearest-neighbour distance is a small
    fraction of the surface's spacing, and a ball of a few such spacings falls
    through the gaps between clumps into hundreds of shells.
    """
    dist = cKDTree(pts).query(pts, k=9)[0]  # itself, then its 8 nearest
    return max(float(dist[:, 1].mean()), CLUMP_SPACING_PER_8TH * float(np.median(dist[:, 8])), 1e-12)


def _from_polyhedron(polyhedron: object) -> trimesh.Trimesh:
    """Through an OFF file: the bindings expose vertices and faces only one handle at a time."""
    with tempfile.TemporaryDirectory(prefix="selfsample-mesh-") as folder:
        path = Path(folder) / "mesh.off"
        polyhedron.write_to_file(str(path))  # type: ignore[attr-defined]
        if not path.exists():
            raise RuntimeError("CGAL could not write the reconstructed mesh")
        mesh = trimesh.load(path, file_type="off", process=False, force="mesh")
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError("the reconstruction produced no faces")
    return mesh


#: The mesh files ``write_mesh`` writes, by extension.
MESH_SUFFIXES = (".ply", ".obj", ".stl")
#: The method a mesh is made with when a file is asked for and no method is.
DEFAULT_METHOD: MeshMethod = "alpha_wrap"


def mesh_format(path: str | Path) -> str:
    """``ply``, ``obj`` or ``stl`` from the file's name; ValueError for anything else."""
    suffix = Path(path).suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"{Path(path).name}: a mesh is written as {', '.join(MESH_SUFFIXES)}, not {suffix or 'no'!r}")
    return suffix[1:]


def write_mesh(path: str | Path, mesh: trimesh.Trimesh) -> None:
    """Write atomically (binary PLY or STL, or OBJ), the format from the name."""
    kind = mesh_format(path)
    atomic_write(Path(path), lambda handle: handle.write(_encoded(mesh, kind)))


def _encoded(mesh: trimesh.Trimesh, kind: str) -> bytes:
    data = mesh.export(file_type=kind)
    return data.encode() if isinstance(data, str) else bytes(data)

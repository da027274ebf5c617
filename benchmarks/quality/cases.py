"""The benchmark's inputs, made deterministically from ``../shared/data``.

Every case lives in one normalised frame: the ground-truth mesh (or, for a
real scan, the scan itself) is centred on its bounding-box centre and scaled
to a bounding-box diagonal of 1. Noise levels, thresholds and densities are
therefore fractions of the diagonal and comparable between cases, and the
engine sees the same coordinates as the metrics.

Fixed seeds make a case bit-identical between runs, so a table row can be
recomputed by anyone from the code alone; generated files are never committed.
"""

from __future__ import annotations

import os
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh

from . import families

#: Where the meshes and scans live unless ``--data`` or ``SELFSAMPLE_DATA`` says otherwise.
DEFAULT_DATA_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data"

CASE_NAMES = ("sharp", "blocks", "sparse", "denoise-0.5", "denoise-1.0", "anchor", "leg")

#: Points per synthetic case (the issue asks for about 20k).
CASE_POINTS = 20_000


class DataMissing(RuntimeError):
    """A case's source file is absent; the caller skips the case with this reason."""


@dataclass(frozen=True)
class Case:
    """One benchmark input and what is known about its truth.

    ``noise_sigma`` is the per-axis standard deviation of the added Gaussian
    noise in the unit frame (0 when none was added or it is unknown);
    ``target_points`` is the output size every upsampling method is asked
    for, so methods are compared at the same size. It is 2x the input for
    the upsampling cases because CGAL's EAR grows superlinearly past that
    (on the sharp case: 30k points 0.4 s, 40k 5.4 s, 50k 26 s, 80k 342 s).
    """

    name: str
    kind: str  # sharp | sparse | denoise | real
    mode: str  # the engine mode that fits the case
    points: np.ndarray
    mesh: trimesh.Trimesh | None
    noise_sigma: float
    has_outliers: bool
    target_points: int
    description: str
    seed: int
    facts: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.points)


def data_dir(override: str | Path | None = None) -> Path:
    """The folder with fandisk.obj, spot.obj, anchor.xyz and scanned_leg.xyz."""
    if override is not None:
        return Path(override)
    env = os.environ.get("SELFSAMPLE_DATA")
    return Path(env) if env else DEFAULT_DATA_DIR


def _require(path: Path) -> Path:
    if not path.is_file():
        raise DataMissing(f"{path} is absent (the shared data folder is not mounted here)")
    return path


def normalised_mesh(path: Path) -> trimesh.Trimesh:
    """The mesh centred on its bounding box and scaled to a unit diagonal."""
    mesh = trimesh.load(_require(path), force="mesh", process=True)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(1.0 / float(np.linalg.norm(mesh.extents)))
    return mesh


def normalise_points(points: np.ndarray) -> np.ndarray:
    """``points`` centred on their bounding box and scaled to a unit diagonal."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (points - (lo + hi) / 2) / float(np.linalg.norm(hi - lo))


def sample_uniform(mesh: trimesh.Trimesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform surface samples and the faces they lie on."""
    pts, faces = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64), np.asarray(faces)


def add_noise(points: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Isotropic Gaussian noise, ``sigma`` per axis (unit frame)."""
    return points + rng.normal(0.0, sigma, points.shape)


def replace_with_outliers(points: np.ndarray, share: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Replace ``share`` of the points by uniform points in the bounding box
    grown by 10%, the classic model of stray scanner returns.

    Returns the new cloud and the indices that were replaced.
    """
    out = points.copy()
    idx = rng.choice(len(points), size=int(round(share * len(points))), replace=False)
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.1 * (hi - lo)
    out[idx] = rng.uniform(lo - pad, hi + pad, size=(len(idx), 3))
    return out, idx


def sample_graded(mesh: trimesh.Trimesh, n: int, ratio: float, seed: int, pool_factor: int = 20) -> np.ndarray:
    """``n`` samples whose density falls linearly by ``ratio`` along the
    mesh's longest axis.

    A large uniform pool is thinned with probability proportional to
    ``1 + (ratio - 1) * t`` (t in [0, 1] along the axis), so the densest end
    is ``ratio`` times denser than the sparsest; the pool is 20x the output,
    so drawing without replacement barely flattens the profile.
    """
    pool, _ = sample_uniform(mesh, n * pool_factor, seed)
    axis = int(np.argmax(mesh.extents))
    coord = pool[:, axis]
    t = (coord - coord.min()) / (coord.max() - coord.min())
    weight = 1.0 + (ratio - 1.0) * t
    rng = np.random.default_rng(seed + 1)
    pick = rng.choice(len(pool), size=n, replace=False, p=weight / weight.sum())
    return pool[pick]


def noisy_sharp_case(name: str, mesh: trimesh.Trimesh, n: int, seed: int, what: str) -> Case:
    """A sharp-mode case: ``n`` uniform samples of ``mesh``, noise 0.5% of the
    diagonal, 2% of the points replaced by outliers."""
    sigma, share = 0.005, 0.02
    pts, _ = sample_uniform(mesh, n, seed)
    rng = np.random.default_rng(seed)
    pts = add_noise(pts, sigma, rng)
    pts, _ = replace_with_outliers(pts, share, rng)
    return Case(
        name=name,
        kind="sharp",
        mode="sharp",
        points=pts,
        mesh=mesh,
        noise_sigma=sigma,
        has_outliers=True,
        target_points=2 * n,
        seed=seed,
        description=f"{what}, {n} uniform samples, Gaussian noise sigma={sigma} (of the diagonal), {share:.0%} outliers",
    )


def make_sharp(root: Path, n: int = CASE_POINTS) -> Case:
    """fandisk, uniform, noise 0.5% of the diagonal, 2% outliers."""
    return noisy_sharp_case("sharp", normalised_mesh(root / "fandisk.obj"), n, 11, "fandisk")


def blocks_mesh() -> trimesh.Trimesh:
    """A box, a cylinder standing on it, a tilted cube and a cone: straight and
    circular creases, convex, at 90 degrees and at other angles, normalised."""
    box = trimesh.creation.box((1.0, 0.6, 0.35))
    cylinder = trimesh.creation.cylinder(0.18, 0.5, sections=64)
    cylinder.apply_translation((0.0, 0.0, 0.42))
    cube = trimesh.creation.box((0.4, 0.4, 0.4))
    cube.apply_transform(trimesh.transformations.rotation_matrix(np.radians(35), (1, 1, 0)))
    cube.apply_translation((0.75, 0.0, 0.1))
    cone = trimesh.creation.cone(0.2, 0.35, sections=48)
    cone.apply_translation((-0.7, 0.1, -0.1))
    mesh = trimesh.util.concatenate([box, cylinder, cube, cone])
    lo, hi = mesh.bounds
    mesh.apply_translation(-(lo + hi) / 2)
    mesh.apply_scale(1 / float(np.linalg.norm(hi - lo)))
    return mesh


def make_blocks(n: int = CASE_POINTS) -> Case:
    """The held-out sharp case: :func:`blocks_mesh` (no data file), noised like
    ``sharp``. Added after the sharp defaults were chosen on fandisk, to see
    them on a shape they were not tuned on."""
    return noisy_sharp_case("blocks", blocks_mesh(), n, 21, "blocks (box, cylinder, tilted cube, cone; held out)")


def make_sparse(root: Path, n: int = CASE_POINTS) -> Case:
    """spot, density graded 10x along its longest axis, no noise."""
    seed, ratio = 12, 10.0
    mesh = normalised_mesh(root / "spot.obj")
    pts = sample_graded(mesh, n, ratio, seed)
    return Case(
        name="sparse",
        kind="sparse",
        mode="sparse",
        points=pts,
        mesh=mesh,
        noise_sigma=0.0,
        has_outliers=False,
        target_points=2 * n,
        seed=seed,
        description=f"spot, {n} samples, density falling {ratio:g}x linearly along the longest axis, no noise",
        facts={"density_ratio": ratio},
    )


def make_denoise(root: Path, percent: float, n: int = CASE_POINTS) -> Case:
    """fandisk, uniform, Gaussian noise of ``percent``% of the diagonal."""
    seed, sigma = 13 + int(percent * 10), percent / 100.0
    mesh = normalised_mesh(root / "fandisk.obj")
    pts, _ = sample_uniform(mesh, n, seed)
    pts = add_noise(pts, sigma, np.random.default_rng(seed))
    return Case(
        name=f"denoise-{percent:.1f}",
        kind="denoise",
        mode="denoise",
        points=pts,
        mesh=mesh,
        noise_sigma=sigma,
        has_outliers=False,
        target_points=n,
        seed=seed,
        description=f"fandisk, {n} uniform samples, Gaussian noise sigma={sigma} (of the diagonal)",
    )


def make_real(root: Path, name: str, max_points: int) -> Case:
    """A real scan (no ground truth), normalised, randomly thinned to ``max_points``."""
    files = {"anchor": ("anchor.xyz", "sharp"), "leg": ("scanned_leg.xyz", "sparse")}
    fname, mode = files[name]
    raw = np.loadtxt(_require(root / fname), dtype=np.float64, usecols=(0, 1, 2))
    seed = 14 if name == "anchor" else 15
    total = len(raw)
    if total > max_points:
        raw = raw[np.random.default_rng(seed).choice(total, size=max_points, replace=False)]
    pts = normalise_points(raw)
    return Case(
        name=name,
        kind="real",
        mode=mode,
        points=pts,
        mesh=None,
        noise_sigma=0.0,
        has_outliers=False,
        target_points=2 * len(pts),
        seed=seed,
        description=f"{fname}: {total} scanned points"
        + (f", randomly thinned to {len(pts)}" if total > len(pts) else ""),
    )


def build_case(name: str, root: Path, *, real_max_points: int = CASE_POINTS, points: int = CASE_POINTS) -> Case:
    """The case called ``name`` (one of :data:`CASE_NAMES`); raises DataMissing.

    ``points`` sizes the synthetic cases (smaller for quick tuning runs and
    tests; the report uses the default).
    """
    if name == "sharp":
        return make_sharp(root, points)
    if name == "blocks":
        return make_blocks(points)
    if name == "sparse":
        return make_sparse(root, points)
    if name.startswith("denoise-"):
        return make_denoise(root, float(name.split("-", 1)[1]), points)
    if name in ("anchor", "leg"):
        return make_real(root, name, real_max_points)
    if name.split(":", 1)[0] in FAMILY_PREFIXES:
        return make_family(FamilySpec.parse(name, points), root)
    raise ValueError(
        f"unknown case {name!r}; known: {', '.join(CASE_NAMES)}, fam:<shape>[:<noise%>:<outlier%>:<points>], famdn:..."
    )


def write_case(case: Case, folder: Path) -> Path:
    """Write the case's input as ``<name>.xyz`` so it can be fed to the CLI or service."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{case.name}.xyz"
    tmp = path.with_suffix(".xyz.tmp")
    np.savetxt(tmp, case.points, fmt="%.7f")
    tmp.replace(path)
    return path


# ------------------------------------------------------------ shape families
#: ``fam:`` cases run in sharp mode (a user's default), ``famdn:`` the same inputs in denoise mode.
FAMILY_PREFIXES = {"fam": "sharp", "famdn": "denoise"}
#: Defaults of a family case: Gaussian sigma and outlier share in % (of the diagonal, of the points).
FAMILY_NOISE_PERCENT = 0.25
FAMILY_OUTLIER_PERCENT = 1.0


@dataclass(frozen=True)
class FamilySpec:
    """A parsed ``fam[dn]:<shape>[:<noise%>:<outlier%>:<points>]`` case name."""

    prefix: str
    shape: str
    noise_percent: float = FAMILY_NOISE_PERCENT
    outlier_percent: float = FAMILY_OUTLIER_PERCENT
    points: int = CASE_POINTS

    @classmethod
    def parse(cls, name: str, points: int = CASE_POINTS) -> FamilySpec:
        """Missing fields take the defaults; ``points`` is the size when the name gives none."""
        prefix, *rest = name.split(":")
        if prefix not in FAMILY_PREFIXES or not 1 <= len(rest) <= 4 or not rest[0]:
            raise ValueError(f"bad family case {name!r}: expected {prefix}:<shape>[:<noise%>:<outlier%>:<points>]")
        try:
            families.family_of(rest[0])
        except KeyError:
            raise ValueError(f"unknown shape {rest[0]!r} in {name!r}") from None
        noise, outliers, size = (rest[1:] + ["", "", ""])[:3]  # an empty field is its default
        return cls(
            prefix,
            rest[0],
            float(noise) if noise else FAMILY_NOISE_PERCENT,
            float(outliers) if outliers else FAMILY_OUTLIER_PERCENT,
            int(size) if size else points,
        )

    @property
    def real(self) -> bool:
        return families.family_of(self.shape) == "real"

    @property
    def name(self) -> str:
        """The canonical name: every field written, so variants never share a results row
        (a real scan gets no noise or outliers added, so its name leaves them empty)."""
        if self.real:
            return f"{self.prefix}:{self.shape}:::{self.points}"
        return f"{self.prefix}:{self.shape}:{self.noise_percent:g}:{self.outlier_percent:g}:{self.points}"

    @property
    def mode(self) -> str:
        return FAMILY_PREFIXES[self.prefix]

    @property
    def seed(self) -> int:
        """From the shape and the input's settings, never from the run: a case is the same on every build."""
        return zlib.crc32(self.name.split(":", 1)[1].encode()) % 1_000_000


def make_family(spec: FamilySpec, root: Path) -> Case:
    """A shape of :mod:`benchmarks.quality.families`, sampled, noised and given outliers.

    Kind ``sharp`` (``denoise`` for famdn:) for every synthetic shape, so the
    sharp measures and EAR apply; ``facts['creases']`` says whether the mesh has
    any, which the smooth family's have not. Real shapes are the existing real
    cases (their own size cap, no noise added, no truth) in the spec's mode.
    """
    family = families.family_of(spec.shape)
    if spec.real:
        case = make_real(root, spec.shape, spec.points)
        return replace(case, name=spec.name, mode=spec.mode, facts={"family": family, "shape": spec.shape})
    facts = {"family": family, "shape": spec.shape, "noise_percent": spec.noise_percent}
    facts["outlier_percent"] = spec.outlier_percent
    mesh = families.build_shape(spec.shape)
    sigma, share = spec.noise_percent / 100.0, spec.outlier_percent / 100.0
    pts, _ = sample_uniform(mesh, spec.points, spec.seed)
    rng = np.random.default_rng(spec.seed)
    pts = add_noise(pts, sigma, rng) if sigma > 0 else pts
    pts = replace_with_outliers(pts, share, rng)[0] if share > 0 else pts
    creases = families.has_creases(spec.shape)
    return Case(
        name=spec.name,
        kind="sharp" if spec.mode == "sharp" else "denoise",
        mode=spec.mode,
        points=pts,
        mesh=mesh,
        noise_sigma=sigma,
        has_outliers=share > 0,
        target_points=2 * spec.points if spec.mode == "sharp" else spec.points,
        seed=spec.seed,
        description=f"{family} family: {spec.shape}, {spec.points} uniform samples, Gaussian noise "
        f"sigma={sigma:g} (of the diagonal), {spec.outlier_percent:g}% outliers" + ("" if creases else "; no creases"),
        facts={**facts, "creases": creases},
    )

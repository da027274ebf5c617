"""JobParams: the one model of the engine's job options, shared by the CLI, the API and the worker.

The service adds its own two fields, a job's label and its completion
webhook, in ``worker.request.JobRequest``; the engine never sees them.

Every field that has a per-mode default is ``None`` in the model and is
filled in by :meth:`JobParams.resolved`, so a client that sends only
``mode=sparse`` gets the sparse defaults rather than the sharp ones, and the
stored job record still shows what the client actually asked for.

Where the defaults come from (see ``../shared/reference/NOTES.md``):

* sharp: the lamp demo (curvature labels, k=40, p_S = 0.2), but p_T = 0.6
  rather than its 0.85 (measured on the learning curves: docs/method.md,
  "Departures from the paper").
* sparse: the candle demo (density labels, k=10, p_S = 0.1); p_T is, unless
  given, the positives' share of the surface area, capped at the demo's 0.9
  (see :func:`selfsample.preparation.sparse_target_share`).
* denoise: the noised-camera demo (random disjoint subsets, k=40).

Learning rates, subset sizes and batch sizes are scaled for the CPU-first
network in :mod:`selfsample.network` and were tuned with the benchmarks in
``benchmarks/`` (see docs/figures.md), not copied from the demos. The
post-processing defaults (outlier removal, the crease post-filter in sharp
and denoise modes, density evening in sparse mode, the plane Chamfer loss in
the noisy modes and plain distances in sparse mode, sharp mode's doubled
synthesis subsets, the cosine schedule) were chosen on the learning curves of
``benchmarks/quality/curve.py`` (``benchmarks/quality/CURVES.md``).
"""

from __future__ import annotations

from enum import Enum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Mode(str, Enum):
    """What the consolidation emphasises (the paper's consolidation criterion)."""

    sharp = "sharp"
    sparse = "sparse"
    denoise = "denoise"


DeviceName = Literal["auto", "cpu", "cuda"]
PostFilter = Literal["none", "bilateral", "bilateral_flat", "crease"]
ChamferKind = Literal["squared", "plain", "plane"]
LrSchedule = Literal["constant", "cosine"]
MeshMethod = Literal["none", "advancing_front", "alpha_wrap"]


class ModeDefaults(BaseModel):
    """Concrete values a mode fills in where a client left a field empty."""

    model_config = ConfigDict(frozen=True)

    k: int
    p_target: float
    p_source: float
    lr: float
    batch_size: int
    post_filter: PostFilter = "none"
    post_filter_passes: int = 1
    even_density: bool = False
    chamfer: ChamferKind = "plain"
    synthesis_factor: float = 1.0
    edge_weight: float = 1.0


MODE_DEFAULTS: dict[Mode, ModeDefaults] = {
    # Sharp mode filters only what its labels call flat: bilateral projection
    # raises the precision of the output but pulls points off the edges (edge
    # recall 0.85 -> 0.79 on the benchmark's fandisk); restricted to flat
    # points it keeps the edges as G made them, and the crease projection
    # then puts the sharp points on the faces G rounded (pipeline.post_filter_output).
    # The output draw keeps sharp points twice as often (selfsample.emphasis).
    Mode.sharp: ModeDefaults(
        k=40,
        p_target=0.6,
        p_source=0.2,
        lr=2e-3,
        batch_size=2,
        chamfer="plane",
        synthesis_factor=2.0,
        post_filter="crease",
        edge_weight=2.0,
    ),
    Mode.sparse: ModeDefaults(k=10, p_target=0.9, p_source=0.1, lr=1e-3, batch_size=2, even_density=True),
    # p_target/p_source are unused by the random sampler but kept concrete so
    # a resolved model never carries None.
    # Denoise mode filters like sharp mode: one bilateral pass over everything
    # but the scan's creases, which are projected back onto their faces (on the
    # machined flange at noise 0.25%: edge F 0.55 -> 0.93, the input's 0.82;
    # surface distance 0.00078 -> 0.00075, the best smoother's 0.00089).
    Mode.denoise: ModeDefaults(
        k=40,
        p_target=0.5,
        p_source=0.5,
        lr=2e-3,
        batch_size=2,
        post_filter="crease",
        post_filter_passes=1,
        chamfer="plane",
    ),
}


#: The stop criterion's floor unless given (never above max_iterations).
DEFAULT_MIN_ITERATIONS = 300


class JobParams(BaseModel):
    """Options of one consolidation job; every field is validated here."""

    model_config = ConfigDict(extra="forbid", use_enum_values=False)

    mode: Mode = Field(Mode.sharp, description="sharp, sparse or denoise")
    points: int | None = Field(
        None,
        ge=1,
        le=20_000_000,
        description="points in the output; default: 4x the input up to 1,000,000, and never fewer than the input",
    )
    time_budget: float = Field(300.0, gt=0, le=7 * 24 * 3600, description="wall-clock seconds of training at most")
    max_iterations: int = Field(20_000, ge=1, le=10_000_000, description="training iterations at most")
    min_iterations: int | None = Field(
        None,
        ge=0,
        description="the stop criterion never fires before this many iterations; default: 300, or max_iterations if smaller",
    )
    subset_size: int | None = Field(
        None,
        ge=64,
        le=200_000,
        description="points per source subset; default: 10% of the input within [2048, 2048 on CPU / 8192 on CUDA]",
    )
    target_size: int | None = Field(
        None,
        ge=64,
        le=800_000,
        description="points per target subset; default: as many as the balance allows, up to 4x subset_size",
    )
    patch_size: int | None = Field(
        None,
        ge=0,
        le=20_000_000,
        description=(
            "points per local patch (a random seed point and its nearest points) that training and synthesis "
            "draw subsets from, so they keep the scan's own resolution; 0: subsets of the whole scan; "
            "default: 2 x (subset_size + target_size), so scans up to about 20k points on CPU use the whole scan"
        ),
    )
    p_target: float | None = Field(None, ge=0.0, le=1.0, description="share of positive points in each target subset")
    p_source: float | None = Field(None, ge=0.0, le=1.0, description="share of positive points in each source subset")
    k: int | None = Field(None, ge=3, le=256, description="neighbours for normals and labels")
    lr: float | None = Field(None, gt=0, le=1.0, description="Adam learning rate")
    batch_size: int | None = Field(None, ge=1, le=64, description="subset pairs per iteration")
    eval_interval: int = Field(50, ge=1, le=100_000, description="iterations between novelty evaluations")
    patience: int = Field(8, ge=1, le=1000, description="evaluations without improvement before stopping")
    chamfer: ChamferKind | None = Field(
        None,
        description=(
            "the reconstruction loss: plane (each output point against the plane of its nearest targets, "
            "for noisy scans), plain point distances, or squared (the paper's equation)"
        ),
    )
    lr_schedule: LrSchedule = Field(
        "cosine", description="constant, or cosine: decay to near zero as the time budget (or iteration cap) runs out"
    )
    remove_outliers: bool = Field(
        True, description="drop input outliers before labelling and training (see selfsample.outliers)"
    )
    post_filter: PostFilter | None = Field(
        None,
        description="none; bilateral: edge-aware bilateral filtering of the output, the paper's last step; "
        "bilateral_flat: the same, only for output points the sharp labels call flat; "
        "crease: bilateral_flat, then the points they call sharp projected onto the two faces fitted "
        "around them, or onto their crease (default in sharp mode)",
    )
    post_filter_passes: int | None = Field(
        None, ge=1, le=10, description="bilateral passes when post_filter is bilateral, bilateral_flat or crease"
    )
    edge_weight: float | None = Field(
        None,
        ge=1.0,
        le=16.0,
        description=(
            "synthesise twice the points and keep those the sharp labels mark this many times as often "
            "(more points on the edges); 1: no emphasis; default: 2 in sharp mode, 1 otherwise"
        ),
    )
    synthesis_factor: float | None = Field(
        None,
        ge=0.25,
        le=8.0,
        description=(
            "synthesis subsets hold this many times the points of a training subset (at most half the input); "
            "default: 2 in sharp mode (finer neighbourhoods resolve edges), 1 otherwise"
        ),
    )
    even_density: bool | None = Field(
        None, description="synthesise extra points and keep an evenly dense subset (default: on in sparse mode)"
    )
    include_input: bool = Field(False, description="append the input points to the output")
    remove_strays: bool = Field(
        True, description="drop synthesised points with no input support (see selfsample.strays)"
    )
    mesh: MeshMethod = Field(
        "none",
        description=(
            "also reconstruct a surface from the output (see selfsample.mesh): none; advancing_front "
            "(interpolates the output points, so its creases stay; may leave holes where the output is thin); "
            "alpha_wrap (always watertight; edges rounded to about 4 point spacings)"
        ),
    )
    seed: int = Field(0, ge=0, le=2**32 - 1, description="random seed; same seed, same result")
    device: DeviceName = Field("auto", description="auto (cuda when present), cpu or cuda")

    @model_validator(mode="after")
    def _check_fractions(self) -> JobParams:
        if self.p_target is not None and self.p_source is not None:
            if self.p_source > self.p_target:
                raise ValueError("p_source must not exceed p_target (the paper: 0 <= p_S <= p_T <= 1)")
        if self.even_density and self.edge_weight is not None and self.edge_weight > 1:
            raise ValueError(
                "even_density and an edge_weight above 1 both choose which synthesised points to keep; ask for one"
            )
        if self.min_iterations is not None and self.min_iterations > self.max_iterations:
            raise ValueError(
                f"min_iterations ({self.min_iterations}) must not exceed max_iterations ({self.max_iterations})"
            )
        return self

    def resolved(self) -> JobParams:
        """A copy with every per-mode default filled in (subset_size/points stay
        input-dependent and are resolved by :func:`resolve_sizes`). The copy's
        filled-in fields still read as optional: :meth:`ResolvedParams.of`
        gives them typed as set."""
        d = MODE_DEFAULTS[self.mode]
        return self.model_copy(
            update={
                "k": self.k if self.k is not None else d.k,
                "p_target": self.p_target if self.p_target is not None else d.p_target,
                "p_source": self.p_source if self.p_source is not None else d.p_source,
                "lr": self.lr if self.lr is not None else d.lr,
                "batch_size": self.batch_size if self.batch_size is not None else d.batch_size,
                "min_iterations": (
                    self.min_iterations
                    if self.min_iterations is not None
                    else min(DEFAULT_MIN_ITERATIONS, self.max_iterations)
                ),
                "post_filter": self.post_filter if self.post_filter is not None else d.post_filter,
                "post_filter_passes": (
                    self.post_filter_passes if self.post_filter_passes is not None else d.post_filter_passes
                ),
                **self._output_draw(d),
                "chamfer": self.chamfer if self.chamfer is not None else d.chamfer,
                "synthesis_factor": self.synthesis_factor if self.synthesis_factor is not None else d.synthesis_factor,
            }
        )

    def _output_draw(self, d: ModeDefaults) -> dict[str, bool | float]:
        """even_density and edge_weight, each from the mode unless given; both
        choose which synthesised points to keep, so one a client asked for
        turns the mode's default for the other off."""
        weighted = self.edge_weight is not None and self.edge_weight > 1
        even = self.even_density if self.even_density is not None else (d.even_density and not weighted)
        weight = self.edge_weight if self.edge_weight is not None else (1.0 if even else d.edge_weight)
        return {"even_density": even, "edge_weight": weight}


class ResolvedParams(BaseModel):
    """The fields :meth:`JobParams.resolved` fills in, typed as set.

    JobParams keeps them optional (an empty field means "the mode's
    default", and the stored job shows what the client asked for); code
    that reads them from a resolved copy reads them through this view.
    """

    model_config = ConfigDict(frozen=True)

    k: int
    p_target: float
    p_source: float
    lr: float
    batch_size: int
    min_iterations: int
    chamfer: ChamferKind
    post_filter: PostFilter
    post_filter_passes: int
    edge_weight: float
    synthesis_factor: float
    even_density: bool

    @classmethod
    def of(cls, params: JobParams) -> ResolvedParams:
        """The filled-in fields of ``params``, which must come from
        :meth:`JobParams.resolved` (a field still empty raises ValueError)."""
        return cls.model_validate(params, from_attributes=True)


def default_subset_size(n_points: int, cap: int = 2048) -> int:
    """Subset size for an input of ``n_points``.

    The paper uses 5-10% of the input; below ~20k input points that is too
    few points to describe the shape, so small inputs use a larger share
    (at most half, so source and target stay disjoint). ``cap`` bounds the
    cost of an iteration: 2048 on CPU, where more iterations beat bigger
    subsets within a time budget (the paper finds the method insensitive
    to the subset size), 8192 on a GPU (the reference code recommends
    12-14k there; ask for it explicitly).
    """
    if n_points < 2:
        raise ValueError("need at least two points")
    size = max(0.1 * n_points, min(2048, n_points // 2))
    return int(min(size, cap, n_points // 2))


def default_target_size(
    n_points: int, subset_size: int, n_positives: int, p_target: float | None, p_source: float = 0.0
) -> int:
    """Targets only feed a kd-tree, not the network, so they can be larger
    than sources at little cost; a denser target gives a much less noisy
    Chamfer gradient. The size is capped so the target keeps its share of
    positives (p_T) *and* leaves the source its share (p_S) and its points,
    and at 4x the source, past which the kd-tree queries start to cost more
    than they give. Without the source's share in the cap, a scan of 8-17k
    points in sharp or sparse mode trained on sources with no positives at
    all: the target took every one (the sampler serves the target first).
    """
    size = min(n_points - subset_size, 4 * subset_size)
    if p_target is not None and 0 < p_target and n_positives > 0:
        left = n_positives - round(p_source * subset_size)
        size = min(size, int(max(left, 0) / p_target))
    return max(subset_size, size)


#: A default patch holds this many times the points of one source and target.
PATCH_FACTOR = 2.0


def default_patch_size(subset_size: int, target_size: int) -> int:
    """Patch size from the draw's sizes, so the source is as dense, relative
    to the scan, on a 20k-point part as on a 5M-point scan (see
    :mod:`selfsample.patches`)."""
    return int(PATCH_FACTOR * (subset_size + target_size))


#: The default output stops growing at 4x the input here (unless the input is larger).
DENSE_OUTPUT = 1_000_000


def default_output_points(n_points: int) -> int:
    """4x the input, the paper's upsampling, for the scans that need it; a
    scan of 250k points or more is already dense enough that more points
    add memory and time, not detail (the output's points each sit at the
    scan's spacing or finer: a 5M-point scan gets 5M, not 20M)."""
    return max(n_points, min(4 * n_points, DENSE_OUTPUT))

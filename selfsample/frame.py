"""A similarity frame that puts any scan into the unit size the network expects, and back.

The network's neighbourhood radii and learning rates are tuned for a centred
shape of roughly unit size, whatever units the scan came in (millimetres,
metres, survey coordinates 10^5 m from the origin). So training happens in
a unit frame and every output is mapped back with the inverse transform,
giving points in the input's own coordinates and units.

The choice: the centre is the centre of the bounding box (not the mean,
which a dense patch or a few outliers pull aside) and the scale is half the
bounding-box diagonal, so every point lies inside the unit sphere and the
box's corners lie on it -- the PointNet++ convention. The transform is a
uniform scale and a translation only: angles, normals and relative
densities are unchanged, so labels computed in either frame agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Frame:
    """``unit = (points - centre) / scale``; ``points = unit * scale + centre``."""

    centre: np.ndarray  # (3,) float64
    scale: float

    def __post_init__(self) -> None:
        centre = np.asarray(self.centre, dtype=np.float64).reshape(3)
        if not np.isfinite(centre).all():
            raise ValueError("frame centre must be finite")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"frame scale must be positive and finite, got {self.scale}")
        object.__setattr__(self, "centre", centre)
        object.__setattr__(self, "scale", float(self.scale))

    def to_unit(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points in the scan's units -> (N, 3) float64 in the unit frame."""
        return (np.asarray(points, dtype=np.float64) - self.centre) / self.scale

    def from_unit(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) unit-frame points -> (N, 3) float64 in the scan's coordinates and units."""
        return np.asarray(points, dtype=np.float64) * self.scale + self.centre

    def to_dict(self) -> dict[str, object]:
        """Plain values, so a checkpoint or job record can store the frame."""
        return {"centre": [float(c) for c in self.centre], "scale": self.scale}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> Frame:
        return cls(centre=np.asarray(data["centre"], dtype=np.float64), scale=float(data["scale"]))  # type: ignore[arg-type]


def fit_frame(points: np.ndarray) -> Frame:
    """The frame that maps ``points`` into the unit sphere (box corners on its surface)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"expected (N, 3) points, got shape {points.shape}")
    low, high = points.min(axis=0), points.max(axis=0)
    centre = (low + high) / 2.0
    scale = float(np.linalg.norm(high - low)) / 2.0
    if not scale > 0:
        raise ValueError("all points are identical: no frame can scale them")
    return Frame(centre=centre, scale=scale)

"""Scan files and checks for the io tests: clouds, PLY files as other tools write them, expected errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import plyfile
import pytest

from selfsample.io import ScanError, read_scan

N = 300


def cloud(n: int = N, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-5.0, 5.0, (n, 3))


def unit_normals(n: int = N, seed: int = 1) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def write_ply(
    path: Path,
    points: np.ndarray,
    *,
    coord: str = "f4",
    text: bool = False,
    byte_order: str = "<",
    normals: np.ndarray | None = None,
    colours: bool = False,
    intensity: bool = False,
    faces: bool = False,
) -> None:
    """A PLY as other tools write it, made with plyfile directly (not with write_scan)."""
    fields = [("x", coord), ("y", coord), ("z", coord)]
    if normals is not None:
        fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    if colours:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if intensity:
        fields += [("intensity", "f4")]
    vertex = np.zeros(len(points), dtype=fields)
    for i, c in enumerate("xyz"):
        vertex[c] = points[:, i]
    if normals is not None:
        for i, c in enumerate(("nx", "ny", "nz")):
            vertex[c] = normals[:, i]
    if colours:
        vertex["red"] = 200
    if intensity:
        vertex["intensity"] = 0.5
    elements = [plyfile.PlyElement.describe(vertex, "vertex")]
    if faces:
        face = np.empty(len(points) - 2, dtype=[("vertex_indices", "i4", (3,))])
        face["vertex_indices"] = np.stack([np.arange(len(points) - 2) + d for d in range(3)], axis=1)
        elements.append(plyfile.PlyElement.describe(face, "face"))
    plyfile.PlyData(elements, text=text, byte_order=byte_order).write(str(path))


def expect_error(path: Path, *phrases: str, **kwargs) -> str:
    with pytest.raises(ScanError) as info:
        read_scan(path, **kwargs)
    message = str(info.value)
    for phrase in phrases:
        assert phrase in message, f"{phrase!r} not in {message!r}"
    return message

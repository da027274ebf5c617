"""Training checkpoints on disk: written atomically, read back only as tensors and plain values.

A checkpoint comes back from the object store, so whoever can write there
must not be able to run code on the workers through it: it is loaded with
``torch.load(weights_only=True)``, whose unpickler builds only tensors,
containers and numbers. What the state holds is the trainer's business
(:meth:`selfsample.train.Trainer.save_checkpoint`); this module checks that
a file belongs to this engine version and to this input before any of it
is used.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import torch

CHECKPOINT_VERSION = 2  # 2: feature propagation's first layer split in two (network.py)


class StaleCheckpoint(ValueError):
    """A checkpoint of another CHECKPOINT_VERSION: its weights do not fit
    this network. A job caught by a deploy trains again from the start;
    a checkpoint of another input is still refused (a wrong path)."""


class UnsafeCheckpoint(ValueError):
    """A checkpoint holding more than tensors and plain Python values: refused unread.

    Whatever ``torch.load(weights_only=True)`` refuses (any class or function
    other than tensors, containers and numbers, before calling it) lands
    here, as the job's error."""

    def __init__(self) -> None:
        super().__init__(
            "the job's stored checkpoint was refused: it holds objects other than tensors and "
            "plain values (loading it could run code), so it was not loaded; delete the job and submit it again"
        )


def write_checkpoint(state: dict[str, Any], path: Path) -> None:
    """Write ``state`` to ``path`` so a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def read_checkpoint(path: Path, device: torch.device, fingerprint: dict[str, Any]) -> dict[str, Any]:
    """The state saved at ``path``, if it was written for ``fingerprint``
    (raises StaleCheckpoint for another engine version, ValueError for
    another input or configuration, UnsafeCheckpoint for anything but
    tensors and plain values)."""
    try:
        # Everything saved is tensors, dicts, lists, numbers and strings (the numpy RNG's
        # state is a dict of ints), so no allow-list is needed.
        state: dict[str, Any] = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError:
        raise UnsafeCheckpoint() from None
    theirs = state.get("fingerprint") or {}
    if theirs.get("version") != CHECKPOINT_VERSION:
        raise StaleCheckpoint(f"checkpoint {path} was written by another engine version")
    if theirs != fingerprint:
        raise ValueError(f"checkpoint {path} belongs to another input or configuration")
    return state

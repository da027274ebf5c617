"""File listings: what a fault or a hostile request must leave behind, compared before and after."""

from __future__ import annotations

from pathlib import Path


def tree(*roots: Path) -> list[str]:
    """Every file under ``roots`` (relative names), for before/after comparisons."""
    found = []
    for root in roots:
        if root.exists():
            found += sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    return found

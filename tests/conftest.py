"""Shared test fixtures: paths to the real data beside the repository."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PEACHTREE_CSV = SHARED / "data" / "ngsim" / "peachtree_first_10000.csv"


@pytest.fixture
def peachtree_csv() -> Path:
    if not PEACHTREE_CSV.exists():
        pytest.skip(f"real NGSIM rows not found at {PEACHTREE_CSV} (../shared is absent)")
    return PEACHTREE_CSV

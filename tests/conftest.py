from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MOVINGAI = Path(os.environ.get("FUSION_MOVINGAI", ROOT.parent / "shared" / "data" / "movingai"))


@pytest.fixture(scope="session")
def movingai() -> Path:
    if not (MOVINGAI / "AR0500SR.map").exists():
        pytest.skip(f"Moving AI benchmark data not found in {MOVINGAI} (expected ../shared/data/movingai)")
    return MOVINGAI


def read_scen(path: Path) -> list[tuple[tuple[int, int], tuple[int, int], float]]:
    rows = []
    for line in path.read_text().splitlines()[1:]:
        f = line.split("\t")
        if len(f) >= 9:
            rows.append(((int(f[4]), int(f[5])), (int(f[6]), int(f[7])), float(f[8])))
    return rows

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NAV2 = Path(os.environ.get("FUSION_NAV2", ROOT.parent / "shared" / "data" / "nav2"))


@pytest.fixture(scope="session")
def nav2() -> Path:
    if not (NAV2 / "map_circular.yaml").exists():
        pytest.skip(f"Nav2 maps not found in {NAV2} (set FUSION_NAV2 or check out ../shared/data/nav2)")
    return NAV2

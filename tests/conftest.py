"""Shared fixtures: the real logs of tests/data/real and one quick simulated campaign per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import quick_config

REAL_DATA = Path(__file__).resolve().parent / "data" / "real"


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not REAL_DATA.is_dir():
        pytest.fail(f"real logs not found at {REAL_DATA}: they are part of the repository (tests/data/real)")
    return REAL_DATA


@pytest.fixture(scope="session")
def quick_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The quick campaign (three one-minute flights, seed 1), simulated once for the whole test session."""
    root = tmp_path_factory.mktemp("quick") / "campaign"
    simulate_campaign(root, quick_config(seed=1))
    return root


@pytest.fixture(scope="session")
def default_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default thesis-shaped campaign (18 flights, seed 1), simulated once (about 30 s)."""
    from windscope.sim.config import default_config

    root = tmp_path_factory.mktemp("default") / "campaign"
    simulate_campaign(root, default_config(seed=1))
    return root

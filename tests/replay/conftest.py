"""Warehouses to replay: the quick simulated campaign (viewed with its truth) and a real log ingested on its own."""

from __future__ import annotations

from pathlib import Path

import pytest

from windscope.schemas.manifest import load_campaign
from windscope.store.ingest import ingest
from windscope.views import materialise_views

REAL_LOG = "arducopter-3.3-log171.bin"


@pytest.fixture(scope="session")
def quick_warehouse(quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> str:
    """The quick campaign ingested and viewed with --truth (three one-minute flights)."""
    warehouse = str(tmp_path_factory.mktemp("replay") / "warehouse")
    ingest([quick_campaign], warehouse)
    materialise_views(warehouse, truth_dirs={load_campaign(quick_campaign).name: quick_campaign})
    return warehouse


@pytest.fixture(scope="session")
def quick_flights(quick_campaign: Path) -> list[str]:
    """The quick campaign's flight ids, in campaign.toml order."""
    return [f.id for f in load_campaign(quick_campaign).flights]


@pytest.fixture(scope="session")
def real_warehouse(real_data: Path, tmp_path_factory: pytest.TempPathFactory) -> str:
    """A real ArduCopter log ingested on its own: no stations, no RPM logger, no truth, GPS-row time."""
    warehouse = str(tmp_path_factory.mktemp("replay-real") / "warehouse")
    ingest([real_data / REAL_LOG], warehouse)
    materialise_views(warehouse)
    return warehouse


@pytest.fixture(scope="session")
def real_flight(real_warehouse: str) -> str:
    """The flight id ingest gave the real log (grouped as a loose file)."""
    from windscope.store.catalog import committed_flights, open_warehouse

    ((_, flight),) = committed_flights(open_warehouse(real_warehouse))
    return flight

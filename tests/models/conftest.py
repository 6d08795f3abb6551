"""The quick campaign ingested with its views, once per session, for the model tests (read-only: tests that
write predictions or models work on a copy or in tmp_path)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from models_support import QUICK_CAMPAIGN, QUICK_CELLS

from windscope.store.ingest import ingest
from windscope.views import materialise_views


@pytest.fixture(scope="session")
def models_warehouse(quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A warehouse with the quick campaign's views (truth included)."""
    root = tmp_path_factory.mktemp("models") / "warehouse"
    ingest([quick_campaign], str(root))
    materialise_views(str(root), cells=QUICK_CELLS, truth_dirs={QUICK_CAMPAIGN: quick_campaign})
    return root


@pytest.fixture
def writable_warehouse(models_warehouse: Path, tmp_path: Path) -> Path:
    """A private copy of the session warehouse, for tests that write to it."""
    copy = tmp_path / "warehouse"
    shutil.copytree(models_warehouse, copy)
    return copy

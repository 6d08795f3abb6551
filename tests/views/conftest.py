"""The quick campaign ingested and its views materialised once per session, shared read-only by the views tests."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from views_support import CAMPAIGN, CELLS, Views

from windscope.store.ingest import ingest
from windscope.views import materialise_views


@pytest.fixture(scope="session")
def views(quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> Views:
    """The quick campaign's views with truth and histograms (cells=40: the quick campaign is small)."""
    base = tmp_path_factory.mktemp("views")
    ingest([quick_campaign], str(base / "ingested"))
    root = base / "warehouse"
    shutil.copytree(base / "ingested", root)
    summary = materialise_views(
        str(root), cells=CELLS, histogram_dir=base / "hist", truth_dirs={CAMPAIGN: quick_campaign}
    )
    return Views(root=root, ingested=base / "ingested", summary=summary, campaign=quick_campaign)

"""A warehouse ingested from the session's quick campaign, shared read-only by the store tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from windscope.store.ingest import IngestSummary, ingest


@pytest.fixture(scope="session")
def quick_warehouse(quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, IngestSummary]:
    """The quick campaign ingested once, tests that alter it work on a copy."""
    root = tmp_path_factory.mktemp("wh") / "warehouse"
    summary = ingest([quick_campaign], str(root))
    return root, summary

"""What the views tests share: the parameters the quick campaign's views are built with, and a handle on them.

(A plain module beside the tests, found because pytest puts this folder on sys.path; conftest.py builds the
fixture from it.)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import polars as pl

from windscope.views import ViewsSummary

PERIOD = 250_000_000
WINDOW = 10
ROTATIONS = 10
CELLS = 40
CAMPAIGN = "quick-sim"
STATIONS = ("sonic_a", "sonic_b")


@dataclass(frozen=True)
class Views:
    """A warehouse with views: where, the bare ingested copy (no views), the summary and the campaign folder."""

    root: Path
    ingested: Path
    summary: ViewsSummary
    campaign: Path

    def read(self, view: str) -> pl.DataFrame:
        """A view (or stream) table of the warehouse, whole."""
        return pl.read_delta(str(self.root / "tables" / view))

    def flight(self, index: int) -> str:
        """The id of the index-th flight of the views."""
        return self.summary.flights[index].split("/", 1)[1]

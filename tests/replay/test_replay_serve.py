"""The campaign browser: one .rrd per flight served by `rerun server`, queried on loopback, always stopped."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
from rerun.catalog import CatalogClient
from rrd import verify

from windscope.errors import WarehouseError
from windscope.replay import serve_campaign, stop_server, write_campaign

CAMPAIGN = "quick-sim"


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def test_every_flight_of_the_campaign_is_one_segment_of_one_dataset(
    quick_warehouse: str, quick_flights: list[str], tmp_path: Path
) -> None:
    written = write_campaign(quick_warehouse, CAMPAIGN, tmp_path / "browser")
    assert sorted(p.name for p in written.files) == sorted(f"{f}.rrd" for f in quick_flights)
    assert all(verify(p).returncode == 0 for p in written.files)
    process, url = serve_campaign(written.folder, CAMPAIGN, port=_free_port())
    try:
        assert url.startswith("rerun+http://127.0.0.1:")
        client = CatalogClient(url)
        assert CAMPAIGN in client.dataset_names()
        dataset = client.get_dataset(CAMPAIGN)
        assert sorted(dataset.segment_ids()) == sorted(quick_flights)
        timelines = {t.name: t.num_segments for t in dataset.info().timelines}
        assert timelines["utc"] == timelines["flight_time"] == len(quick_flights)
    finally:
        stop_server(process)
    assert process.returncode is not None
    with pytest.raises(ProcessLookupError):  # the wrapper and the server binary it ran are both gone
        os.killpg(process.pid, 0)


def test_a_taken_port_is_an_error_not_a_false_start(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(WarehouseError, match=rf"127.0.0.1:{port}: the port is taken .*choose another with --port"):
            serve_campaign(tmp_path, CAMPAIGN, port=port)

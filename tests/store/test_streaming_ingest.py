"""Streaming ingest: flights set aside between reading and committing come back bit for bit, and the warehouse
holds what reading each flight on its own, pooling the campaign's drifts and applying them gives."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pytest

from windscope.ingest.detect import read_campaign_file
from windscope.ingest.timebase import ClockEstimate, DeviceData, pool_drifts, sync_flight
from windscope.schemas.book import CLOCKS
from windscope.schemas.manifest import MANIFEST_NAME, load_campaign
from windscope.schemas.streams import STREAMS, reader_schema
from windscope.store.commit import read_flight
from windscope.store.ingest import IngestSummary, ingest
from windscope.store.layout import Warehouse
from windscope.store.plan import manifest_plans
from windscope.store.spill import spill_folder
from windscope.store.tables import read_table

_DERIVED = {"position"}  # computed from gnss at commit, not a reader's table


def _expected(campaign_dir: Path) -> dict[str, dict[str, dict[str, pa.Table]]]:
    """flight -> device -> stream -> the reader's table with utc_ns from the drifts pooled over the campaign.

    Each flight is read and estimated alone, as nothing but the public readers and time base do it.
    """
    campaign = load_campaign(campaign_dir / MANIFEST_NAME)
    offsets = {s.id: s.north_offset_deg for s in campaign.stations}
    timezone = campaign.site.timezone
    tables: dict[str, dict[str, dict[str, pa.Table]]] = {}
    own: dict[str, dict[str, ClockEstimate]] = {}
    for flight in campaign.flights:
        results = {
            device: read_campaign_file(path, north_offset_deg=offsets.get(device, 0.0), timezone=timezone)
            for device, path in flight.files.items()
        }
        tables[flight.id] = {device: dict(result.streams) for device, result in results.items()}
        devices = {device: DeviceData(streams=result.streams, clock=result.clock) for device, result in results.items()}
        own[flight.id] = sync_flight(devices, vehicle=campaign.vehicle, overrides=flight.clock_overrides)
    pooled = pool_drifts(own)
    for flight, devices in tables.items():
        for device, streams in devices.items():
            model = pooled[flight][device].model
            for stream, table in streams.items():
                utc = pa.array(model.to_utc(table["device_ns"].to_numpy()), pa.int64())
                streams[stream] = table.set_column(0, table.schema.field("utc_ns"), utc)
    return tables


def _assert_holds_each_flight_read_alone(campaign_dir: Path, root: Path) -> None:
    expected = _expected(campaign_dir)
    wh = Warehouse.at(str(root))
    compared = 0
    for stream in STREAMS:
        if stream in _DERIVED:
            continue
        stored = read_table(wh, stream)
        for flight, devices in expected.items():
            for device, streams in devices.items():
                if stream not in streams or streams[stream].num_rows == 0:
                    continue
                mask = pc.and_(pc.equal(stored["flight"], flight), pc.equal(stored["source"], device))
                got = stored.filter(mask).drop_columns(["campaign", "flight", "source"]).cast(reader_schema(stream))
                assert got.equals(streams[stream].cast(reader_schema(stream))), (stream, flight, device)
                compared += 1
    assert compared >= 2 * len(expected)


def test_the_streamed_warehouse_holds_each_flight_read_alone(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary]
) -> None:
    _assert_holds_each_flight_read_alone(quick_campaign, quick_warehouse[0])


@pytest.mark.slow
def test_the_streamed_default_campaign_holds_each_flight_read_alone_with_pooled_drifts(
    default_campaign: Path, tmp_path: Path
) -> None:
    # The quick campaign's drifts do not move when pooled; the default campaign's rotor-logger drifts do.
    root = tmp_path / "warehouse"
    ingest([default_campaign], str(root))
    clocks = read_table(Warehouse.at(str(root)), CLOCKS)
    assert pc.any(pc.not_equal(clocks["drift_ppm"], clocks["flight_drift_ppm"])).as_py()
    _assert_holds_each_flight_read_alone(default_campaign, root)


def test_a_flight_set_aside_comes_back_bit_for_bit(quick_campaign: Path) -> None:
    plan = manifest_plans(quick_campaign / MANIFEST_NAME, None)[0]
    data = read_flight(plan, lambda _message: None, [])
    with spill_folder() as spill:
        aside = spill.put(data)
        assert aside.devices == {} and aside.raw == {}  # only the clock evidence stays in memory
        assert aside.own == data.own and aside.reports == data.reports
        back = spill.take(aside)
        assert back.raw == data.raw
        assert back.devices.keys() == data.devices.keys()
        for device, streams in data.devices.items():
            assert back.devices[device].keys() == streams.keys()
            for stream, table in streams.items():
                assert back.devices[device][stream].equals(table, check_metadata=True), (device, stream)
        with pytest.raises(KeyError):
            spill.take(aside)  # taken once: the spill keeps nothing of it

"""Ingest memory, continued (issue 12 item 7): what an ingest loads and how glibc's malloc hands large blocks back.

Each case runs in a fresh interpreter: what a process imported, and glibc's mmap threshold, last for its lifetime.
The peak RSS itself is a figure of benchmarks/bench_ingest_memory.py.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from deltalake import DeltaTable

from windscope.errors import WarehouseError
from windscope.schemas.book import CATALOG
from windscope.store.layout import Warehouse
from windscope.store.tables import read_table

REPOSITORY = Path(__file__).resolve().parents[2]

_INGEST = """
import json, sys
from windscope.store.ingest import ingest
summary = ingest([sys.argv[1]], sys.argv[2])
print(json.dumps({"flights": len(summary.flights_ingested), "polars": "polars" in sys.modules}))
"""

# An ingest and a resync of every format, then what they loaded; pandas stays usable with pyarrow afterwards.
_EVERY_FORMAT = """
import json, sys
from windscope.store.ingest import ingest, resync
summary = ingest(sys.argv[2:], sys.argv[1])
resync(sys.argv[1])
loaded = sorted(name for name in ("pandas", "pyarrow.dataset") if name in sys.modules)
import pandas, pyarrow
usable = pyarrow.array(pandas.Series([1.5, None])).null_count == 1
print(json.dumps({"flights": len(summary.flights_ingested), "loaded": loaded, "pandas usable": usable}))
"""

_STATION_CSV = "timestamp,u,v\n2024-05-01T12:00:00.000,1.0,2.0\n2024-05-01T12:00:00.500,1.5,2.5\n"
_STATION_MAPPING = """file = "station.csv"
stream = "wind_ref"
[time]
column = "timestamp"
format = "iso8601"
timezone = "Europe/Berlin"
[columns]
wind_e = { column = "u", unit = "m/s" }
wind_n = { column = "v", unit = "m/s" }
status = { value = 0 }
"""
# Text cells, a constant text, a start time and a dropped row (the empty message): the text paths of the reader.
_EVENTS_CSV = "t,msg\n0.0,LOITER\n0.5,\n1.0,hi\n"
_EVENTS_MAPPING = """file = "events.csv"
stream = "events"
[time]
column = "t"
format = "elapsed_s"
start = "2024-05-01T12:00:00Z"
[columns]
kind = { value = "mode" }
text = "msg"
code = { value = 3 }
"""

# A block of 4 MiB is mapped on its own the first time; once it is freed, glibc's default raises its threshold above
# 4 MiB and serves the next such block from the heap. mallinfo2's hblkhd counts the bytes of mapped blocks.
_LARGE_BLOCK = """
import ctypes, json, sys

class MallocInfo(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallocInfo
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
if sys.argv[1] == "ingest":
    from windscope.store.ingest import _memory_returned
    with _memory_returned():
        pass
size = 4 << 20
libc.free(libc.malloc(size))
block = libc.malloc(size)
print(json.dumps({"mapped": libc.mallinfo2().hblkhd >= size}))
libc.free(block)
"""


def _run(script: str, arguments: list[str], environment: dict[str, str] | None = None) -> dict[str, object]:
    env = {**(os.environ if environment is None else environment), "PYTHONPATH": str(REPOSITORY)}
    done = subprocess.run(
        [sys.executable, "-P", "-c", script, *arguments], env=env, capture_output=True, text=True, check=True
    )
    result: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def _is_glibc() -> bool:
    try:
        os.confstr("CS_GNU_LIBC_VERSION")
    except (ValueError, OSError):
        return False
    return sys.platform.startswith("linux")


def test_an_ingest_of_stamps_in_utc_never_imports_polars(quick_campaign: Path, tmp_path: Path) -> None:
    # The quick campaign's site has no time zone (UTC) and its Gill files carry time stamps: only a named zone needs
    # polars, whose import cost the default campaign's ingest tens of MB of peak RSS.
    result = _run(_INGEST, [str(quick_campaign), str(tmp_path / "wh")])
    assert result["flights"] == 3
    assert result["polars"] is False


def _telemetry_log(path: Path) -> Path:
    """A short MAVLink telemetry log (.tlog) by pymavlink's own encoder: heartbeats and attitudes, 10 Hz."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    start_us = 1_717_000_000_000_000
    records = bytearray()
    for k in range(20):
        for offset_us, message in (
            (0, mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)),
            (1000, mavlink.MAVLink_attitude_message(k * 100, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)),
        ):
            records += (start_us + k * 100_000 + offset_us).to_bytes(8, "big") + message.pack(vehicle)
    path.write_bytes(bytes(records))
    return path


def test_an_ingest_of_every_format_never_imports_pandas_or_pyarrow_dataset(
    quick_campaign: Path, real_data: Path, tmp_path: Path
) -> None:
    # pyarrow imports pandas (when installed, as here) the first time it is handed anything but Arrow data, and
    # pyarrow.dataset imports it outright: 34 MB of the default campaign's peak RSS (benchmarks/RESULTS.md).
    (tmp_path / "station.csv").write_text(_STATION_CSV)
    (tmp_path / "station.toml").write_text(_STATION_MAPPING)
    (tmp_path / "events.csv").write_text(_EVENTS_CSV)
    (tmp_path / "events.toml").write_text(_EVENTS_MAPPING)
    sources = [
        quick_campaign,  # DataFlash, UBX, Gill, RPM logger, from a campaign.toml
        real_data / "arducopter-3.3-log171.bin",
        real_data / "px4-sample.ulg",
        real_data / "ublox-mixed.ubx",
        real_data / "ros2" / "talker-mcap",
        tmp_path / "station.toml",
        tmp_path / "events.toml",
        _telemetry_log(tmp_path / "flight.tlog"),
    ]
    warehouse = tmp_path / "wh"
    result = _run(_EVERY_FORMAT, [str(warehouse), *map(str, sources)])
    formats = set(read_table(Warehouse.at(warehouse), CATALOG)["format"].to_pylist())
    assert formats == {"dataflash", "ubx", "gill", "rpmlog", "ulog", "rosbag2", "mapped-csv", "tlog"}
    assert result["loaded"] == []
    assert result["pandas usable"] is True


def test_a_table_with_deletion_vectors_is_refused_not_misread(
    quick_warehouse: tuple[Path, object], tmp_path: Path
) -> None:
    # Tables are read by their data files (pyarrow.dataset imports pandas), which is right only without deletion
    # vectors: windscope never writes them, another tool may have turned them on.
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    DeltaTable(str(root / CATALOG)).alter.set_table_properties({"delta.enableDeletionVectors": "true"})
    with pytest.raises(WarehouseError, match=r"catalog: the Delta table uses deletionVectors, which windscope never"):
        read_table(Warehouse.at(root), CATALOG)


def _without_threshold() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "MALLOC_MMAP_THRESHOLD_"}


@pytest.mark.skipif(not _is_glibc(), reason="glibc's malloc only")
def test_large_blocks_stay_mapped_after_an_ingest_started() -> None:
    assert _run(_LARGE_BLOCK, ["alone"], _without_threshold()) == {"mapped": False}  # glibc's default
    assert _run(_LARGE_BLOCK, ["ingest"], _without_threshold()) == {"mapped": True}


@pytest.mark.skipif(not _is_glibc(), reason="glibc's malloc only")
def test_an_mmap_threshold_the_user_set_is_kept() -> None:
    environment = {**_without_threshold(), "MALLOC_MMAP_THRESHOLD_": str(8 << 20)}
    assert _run(_LARGE_BLOCK, ["ingest"], environment) == {"mapped": False}

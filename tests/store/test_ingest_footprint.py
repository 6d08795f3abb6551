"""Ingest memory, continued (issue 12 item 7): what an ingest loads and how glibc's malloc hands large blocks back.

Each case runs in a fresh interpreter: what a process imported, and glibc's mmap threshold, last for its lifetime.
The peak RSS itself is a figure of benchmarks/bench_ingest_memory.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[2]

_INGEST = """
import json, sys
from windscope.store.ingest import ingest
summary = ingest([sys.argv[1]], sys.argv[2])
print(json.dumps({"flights": len(summary.flights_ingested), "polars": "polars" in sys.modules}))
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

"""Ingest memory (issue 12 item 7): the allocators give what each flight freed back to the system.

deltalake and polars bring their own jemalloc, which by default keeps freed pages resident for ten seconds; during
an ingest those of every flight's Delta writes piled up into the peak RSS. ``import windscope`` sets jemalloc's
options before any windscope module loads those libraries; those cases run in a fresh interpreter, since jemalloc
reads its options once, when a library loads it. pyarrow allocates from the C library's malloc while an ingest
runs. The peak itself is a figure of benchmarks/bench_ingest_memory.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pytest

import windscope
from windscope.store.ingest import _memory_returned, ingest

REPOSITORY = Path(__file__).resolve().parents[2]

_FREED = """
import json
import windscope
import polars as pl

def rss_mb():
    with open("/proc/self/status", encoding="ascii") as status:
        return next(int(line.split()[1]) / 1024 for line in status if line.startswith("VmRSS:"))

before = rss_mb()
column = pl.int_range(0, 10_000_000, eager=True).cast(pl.Float64) * 2.0
held = rss_mb() - before
del column
print(json.dumps({"held_mb": held, "left_mb": rss_mb() - before}))
"""

_ORDER = """
import json, os, sys
import windscope
loaded = sorted(name for name in ("deltalake", "polars") if name in sys.modules)
value = os.environ.get(windscope.JEMALLOC_CONF_VARIABLE)
import windscope.store.ingest
print(json.dumps({"loaded_before": loaded, "value": value, "loaded_after": "deltalake" in sys.modules}))
"""


def _run(script: str, environment: dict[str, str]) -> dict[str, object]:
    env = {**environment, "PYTHONPATH": str(REPOSITORY)}
    done = subprocess.run([sys.executable, "-P", "-c", script], env=env, capture_output=True, text=True, check=True)
    result: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def _without_variable() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != windscope.JEMALLOC_CONF_VARIABLE}


def test_windscope_sets_the_jemalloc_options_before_deltalake_and_polars_load() -> None:
    result = _run(_ORDER, _without_variable())
    assert result == {"loaded_before": [], "value": windscope.JEMALLOC_CONF, "loaded_after": True}


def test_a_jemalloc_setting_of_the_users_own_is_kept() -> None:
    own = "dirty_decay_ms:5000"
    result = _run(_ORDER, {**_without_variable(), windscope.JEMALLOC_CONF_VARIABLE: own})
    assert result["value"] == own


def test_memory_polars_freed_leaves_the_process_after_import_windscope() -> None:
    result = _run(_FREED, _without_variable())
    held, left = float(str(result["held_mb"])), float(str(result["left_mb"]))
    # 10 million doubles are 80 MB; with jemalloc's default decay all of them stay resident after the delete.
    assert held > 60
    assert left < held / 4


def test_pyarrow_allocates_from_malloc_during_an_ingest_and_from_its_own_pool_after(
    quick_campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("ARROW_DEFAULT_MEMORY_POOL", raising=False)
    before = pa.default_memory_pool().backend_name
    during: set[str] = set()
    ingest([quick_campaign], str(tmp_path / "wh"), progress=lambda _: during.add(pa.default_memory_pool().backend_name))
    assert during == {"system"}
    assert pa.default_memory_pool().backend_name == before


def test_an_arrow_allocator_the_user_chose_is_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ARROW_DEFAULT_MEMORY_POOL", "mimalloc")
    before = pa.default_memory_pool().backend_name
    with _memory_returned():
        assert pa.default_memory_pool().backend_name == before

"""The package face of windscope.ingest: every name in __all__ is there, and importing it loads no reader library."""

from __future__ import annotations

import subprocess
import sys

from windscope import ingest
from windscope.ingest.detect import detect
from windscope.ingest.registry import READERS


def test_every_exported_name_is_there() -> None:
    assert all(hasattr(ingest, name) for name in ingest.__all__)
    # The function, not the module of the same name.
    assert ingest.detect is detect and ingest.READERS is READERS


def test_importing_the_package_loads_no_reader_library() -> None:
    code = "import sys, windscope.ingest; print(sorted({'polars', 'pymavlink', 'pyulog'} & set(sys.modules)))"
    loaded = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert loaded.strip() == "[]"

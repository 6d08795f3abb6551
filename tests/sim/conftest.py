"""The quick campaign with its flight controller as ROS 2 bags, simulated once per session by the command line."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

WINDSCOPE = shutil.which("windscope", path=str(Path(sys.executable).parent))


@pytest.fixture(scope="session")
def ros2_quick_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``windscope simulate DIR --quick --fc-format ros2`` (seed 1): the quick campaign's flights, sensors and truth
    byte for byte, with each flight controller log a rosbag2 bag in MCAP storage."""
    assert WINDSCOPE is not None, "the windscope console script is not installed in this environment"
    root = tmp_path_factory.mktemp("ros2") / "campaign"
    done = subprocess.run(
        [WINDSCOPE, "simulate", str(root), "--quick", "--fc-format", "ros2", "--json"],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["flights"] == 3
    return root

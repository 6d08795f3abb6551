"""The replay as a person sees it: the real rerun viewer under Xvfb (Mesa's software Vulkan) takes a screenshot.

Runs in CI (which installs xvfb, xauth and mesa-vulkan-drivers); skipped only where xvfb-run is absent.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from PIL import Image
from rrd import RERUN

from windscope.replay import replay
from windscope.replay.log import STATION_COLOURS, TRAJECTORY_COLOUR, TRUTH_COLOUR

XVFB_RUN = shutil.which("xvfb-run")
WINDOW = "1280x720"
# A screen larger than the window puts the pointer (at the screen's centre) outside it: no hover tooltip over a view.
SCREEN = "-screen 0 2600x1500x24"

# Where the blueprint puts the views, as fractions of the window (x0, y0, x1, y1): the 3D scene top left, the wind
# plots top right.
SCENE = (0.02, 0.08, 0.58, 0.55)
WIND_PLOTS = (0.62, 0.08, 0.98, 0.55)


def screenshot(rrd: Path, png: Path) -> npt.NDArray[np.uint8]:
    """The viewer's screenshot of ``rrd`` as an RGB array."""
    assert XVFB_RUN is not None
    done = subprocess.run(
        [XVFB_RUN, "-a", "-s", SCREEN, RERUN, str(rrd), "--screenshot-to", str(png), "--window-size", WINDOW],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0 and png.is_file(), done.stderr[-2000:]
    return np.asarray(Image.open(png).convert("RGB"))


def pixels_near(image: npt.NDArray[np.uint8], box: tuple[float, ...], colour: tuple[int, int, int]) -> int:
    """Pixels within the box whose colour is within 40 (per channel) of ``colour``."""
    h, w, _ = image.shape
    x0, y0, x1, y1 = box
    region = image[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w)].astype(np.int16)
    return int((np.abs(region - np.array(colour)) <= 40).all(axis=-1).sum())


@pytest.mark.slow
@pytest.mark.skipif(XVFB_RUN is None, reason="xvfb-run is not installed (Debian: xvfb xauth mesa-vulkan-drivers)")
def test_the_viewer_draws_the_scene_and_the_wind_plots(
    quick_warehouse: str, quick_flights: list[str], tmp_path: Path
) -> None:
    rrd = tmp_path / "flight.rrd"
    replay(quick_warehouse, [quick_flights[0]], save=rrd)
    image = screenshot(rrd, tmp_path / "shot.png")
    assert image.std() > 10, "the screenshot is uniform"
    # The 3D view draws the trajectory and the stations; the wind plots draw the station's and the true wind.
    assert pixels_near(image, SCENE, TRAJECTORY_COLOUR) > 200
    assert pixels_near(image, SCENE, STATION_COLOURS[0]) > 50
    assert pixels_near(image, WIND_PLOTS, TRUTH_COLOUR) > 200
    assert pixels_near(image, WIND_PLOTS, STATION_COLOURS[0]) > 200

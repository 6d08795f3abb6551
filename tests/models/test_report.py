"""The evaluation report of a small GRU on the quick campaign: its files, its numbers against metrics.json, and
the page as a real browser (headless Chromium) shows it."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from windscope.models.config import ModelConfig
from windscope.models.evaluate import EvaluateSummary, evaluate
from windscope.models.training import train_model

TEST_FLIGHT = "2021-09-12_f1"  # quick_config's test flight
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def reported(models_warehouse: Path, tmp_path_factory: pytest.TempPathFactory) -> EvaluateSummary:
    """A small hybrid GRU with rotor speeds, trained for two epochs on a copy of the quick warehouse and evaluated."""
    root = tmp_path_factory.mktemp("report")
    warehouse = root / "warehouse"
    shutil.copytree(models_warehouse, warehouse)
    model = train_model(warehouse, ModelConfig(kind="gru", epochs=2, hidden=(16, 8)), out=root / "gru")
    assert model.directory is not None
    return evaluate(warehouse, model.directory, report_dir=root / "report", predictions=False)


class _Page(HTMLParser):
    """The report's images and its cells that show a number of metrics.json."""

    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.cells: list[tuple[list[str], float, str]] = []
        self._open: tuple[list[str], float] | None = None
        self._text = ""

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        found = dict(attrs)
        if tag == "img":
            self.images.append(str(found["src"]))
        if tag == "td" and found.get("data-metric"):
            self._open = (json.loads(str(found["data-metric"])), float(found.get("data-scale") or 1.0))
            self._text = ""

    def handle_data(self, data: str) -> None:
        if self._open is not None:
            self._text += data

    def handle_endtag(self, tag: str) -> None:
        if tag == "td" and self._open is not None:
            self.cells.append((*self._open, self._text.strip()))
            self._open = None


def _page(summary: EvaluateSummary) -> _Page:
    assert summary.report is not None
    page = _Page()
    page.feed(Path(summary.report).read_text(encoding="utf-8"))
    return page


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC and head[12:16] == b"IHDR", f"{path.name} is not a PNG"
    width, height = struct.unpack(">II", head[16:24])
    return width, height


def test_every_figure_is_written_and_is_a_png(reported: EvaluateSummary) -> None:
    assert reported.report is not None
    folder = Path(reported.report).parent
    page = _page(reported)
    expected = {
        "split_errors.png",
        "scatter.png",
        f"series_{TEST_FLIGHT}.png",
        f"speed_direction_{TEST_FLIGHT}.png",
        "calibration.png",
        "averaging.png",
        "moving_rmse.png",
        "speed_histogram.png",
        "spectra.png",
        "history.png",
    }
    assert set(page.images) == expected
    for name in page.images:
        width, height = _png_size(folder / name)
        assert width >= 400 and height >= 300, name


def test_numbers_shown_equal_metrics_json(reported: EvaluateSummary) -> None:
    metrics = json.loads(Path(reported.metrics_file).read_text())
    page = _page(reported)
    shown: set[tuple[str, ...]] = set()
    for keys, scale, text in page.cells:
        value: Any = metrics
        for key in keys:
            value = value[int(key)] if isinstance(value, list) else value[key]
        if value is None:
            assert text == "\u2013", keys
            continue
        digits = len(text.split(".")[1]) if "." in text else 0
        assert float(text) == pytest.approx(round(value * scale, digits), abs=0.6 * 10**-digits), keys
        shown.add(tuple(keys))
    # Every error of every split and every floor on the test samples is on the page.
    for split, by_against in metrics["splits"].items():
        for against, errors in by_against.items():
            assert all(("splits", split, against, f) in shown for f in errors), (split, against)
    for name, by_against in metrics["floor"]["test"].items():
        for against in by_against:
            assert ("floor", "test", name, against, "rmse") in shown
    assert ("floor", "stations", "sonic_a/sonic_b", "rmse") in shown
    assert any(keys[:2] == ("averaging", "curves") for keys in shown)
    assert ("weibull", "estimate", "shape_k") in shown


def _chromium(*args: str, profile: Path) -> subprocess.CompletedProcess[str]:
    assert CHROMIUM is not None
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
    ]
    return subprocess.run([CHROMIUM, *flags, *args], capture_output=True, text=True, timeout=120, check=False)


# The image probe: after load, the page writes each image's src, completeness and natural width into an attribute
# that --dump-dom prints. It is added to a copy of the page; the report itself carries no script.
_PROBE = (
    "<script>window.addEventListener('load', () => document.body.setAttribute('data-images', JSON.stringify("
    "[...document.images].map(i => [i.getAttribute('src'), i.complete, i.naturalWidth]))));</script>"
)


def test_the_report_opens_in_a_real_browser(reported: EvaluateSummary, tmp_path: Path) -> None:
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed; .ci/run installs Debian's chromium package")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    assert reported.report is not None
    report = Path(reported.report)
    shot = tmp_path / "shot.png"
    done = _chromium(f"--screenshot={shot}", "--window-size=1280,2000", report.as_uri(), profile=tmp_path / "p1")
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    import matplotlib.image

    pixels = np.asarray(matplotlib.image.imread(shot))
    assert pixels.shape[:2] == (2000, 1280)
    colours = np.unique(pixels.reshape(-1, pixels.shape[-1]), axis=0)
    assert len(colours) > 50, "the screenshot is blank"

    probe = tmp_path / "probe"
    shutil.copytree(report.parent, probe)
    page = (probe / report.name).read_text(encoding="utf-8").replace("</body>", _PROBE + "</body>")
    (probe / report.name).write_text(page, encoding="utf-8")
    dom = _chromium(
        "--virtual-time-budget=10000", "--dump-dom", (probe / report.name).as_uri(), profile=tmp_path / "p2"
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    parser = _Body()
    parser.feed(dom.stdout)
    assert parser.images is not None, "the probe did not run: no data-images attribute in the dumped DOM"
    loaded = {src: (complete, width) for src, complete, width in parser.images}
    assert set(loaded) == set(_page(reported).images)
    for src, (complete, width) in loaded.items():
        assert complete and width == _png_size(report.parent / src)[0], src


class _Body(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images: list[list[Any]] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        found = dict(attrs)
        if tag == "body" and found.get("data-images"):
            self.images = json.loads(str(found["data-images"]))

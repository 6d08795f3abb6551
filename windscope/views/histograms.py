"""The 2-D body-frame drag histogram before and after grid reduction (thesis figs 6.5 and 6.8), as PNG and Parquet.

"Before" counts every rotated example of the pool (each window once per rotation: body drag does not change under
rotation); "after" counts the training set. Both use the same bins: ``HISTOGRAM_BINS`` per axis over the reduction
grid's span (coarser than the reduction grid, whose 300 x 300 cells hold at most one training example each and
would show nothing but dots).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from windscope.atomic import atomic_write_bytes
from windscope.schemas.views import histogram_schema

__all__ = ["HISTOGRAM_BINS", "HISTOGRAM_STEM", "write_histograms"]

HISTOGRAM_BINS = 60
HISTOGRAM_STEM = "drag_body_histogram"

Array = npt.NDArray[np.float64]


def _counts(points: Array, weight: int, edges: tuple[Array, Array]) -> npt.NDArray[np.int64]:
    # The grid's last edge, lo + (hi - lo), can round below the largest point, which the reduction puts in the last
    # cell (grid_cells clips); clipped the same way here, so that no point falls outside the histogram.
    low, high = [edges[0][0], edges[1][0]], [edges[0][-1], edges[1][-1]]
    inside = np.clip(points, low, high)
    counts, _, _ = np.histogram2d(inside[:, 0], inside[:, 1], bins=[edges[0], edges[1]])
    return (counts * weight).astype(np.int64)


def write_histograms(
    folder: Path, pool: Array, rotations: int, train: Array, grid: tuple[Array, Array]
) -> tuple[str, ...]:
    """Write ``drag_body_histogram.png`` and ``.parquet`` into ``folder``.

    Args:
        folder: output folder (created).
        pool: (drag_bx, drag_by) of each unrotated window of the pool, shape (n, 2).
        rotations: rotations per window (each pool window counts this many times).
        train: (drag_bx, drag_by) of each training example.
        grid: the reduction grid's edges in drag_bx and drag_by; their span is the histogram's.

    Returns:
        The paths written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    folder.mkdir(parents=True, exist_ok=True)
    edges = (
        np.linspace(grid[0][0], grid[0][-1], HISTOGRAM_BINS + 1),
        np.linspace(grid[1][0], grid[1][-1], HISTOGRAM_BINS + 1),
    )
    stages = {"before": _counts(pool, rotations, edges), "after": _counts(train, 1, edges)}
    columns: dict[str, list[object]] = {name: [] for name in histogram_schema().names}
    for stage, counts in stages.items():
        i, j = np.nonzero(counts)
        columns["stage"] += [stage] * i.size
        columns["bx_lo"] += edges[0][i].tolist()
        columns["bx_hi"] += edges[0][i + 1].tolist()
        columns["by_lo"] += edges[1][j].tolist()
        columns["by_hi"] += edges[1][j + 1].tolist()
        columns["count"] += counts[i, j].tolist()
    table = pa.Table.from_pydict(columns, schema=histogram_schema())
    parquet = folder / f"{HISTOGRAM_STEM}.parquet"
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    atomic_write_bytes(parquet, sink.getvalue().to_pybytes())

    figure, axes = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
    titles = {
        "before": f"before reduction ({int(stages['before'].sum()):,} rotated examples)",
        "after": f"after reduction (training set, {int(stages['after'].sum()):,})",
    }
    for axis, (stage, counts) in zip(axes, stages.items(), strict=True):
        shown = np.where(counts > 0, counts, np.nan).T
        image = axis.pcolormesh(edges[0], edges[1], shown, norm=LogNorm(vmin=1, vmax=max(int(counts.max()), 2)))
        axis.set_title(titles[stage])
        axis.set_xlabel("body drag D_bx (N)")
        axis.set_ylabel("body drag D_by (N)")
        axis.set_aspect("equal")
        figure.colorbar(image, ax=axis, label="examples per bin")
    png = folder / f"{HISTOGRAM_STEM}.png"
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    atomic_write_bytes(png, buffer.getvalue())
    return str(png), str(parquet)

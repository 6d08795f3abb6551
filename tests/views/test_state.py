"""The state view: one row per grid interval, gap flags, and the in-memory builder that the stored view comes from."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import polars as pl
from views_support import CAMPAIGN, PERIOD, STATIONS, Views

from windscope.schemas.views import state_schema
from windscope.views import STATE_STREAMS, TRUTH_COLUMNS, flight_state, position_source, read_truth
from windscope.views.state import interval_sums


def _streams(views: Views, flight: str) -> dict[str, pl.DataFrame]:
    return {
        name: views.read(name).filter(pl.col("flight") == flight).select(columns)
        for name, columns in STATE_STREAMS.items()
    }


def test_views_have_the_contract_columns_and_one_row_per_interval(views: Views) -> None:
    state, features = views.read("state"), views.read("features")
    assert state.columns == state_schema(list(STATIONS)).names
    assert views.summary.rows["state"] == state.height == features.height > 0
    assert len(views.summary.flights) == 3
    for (flight,), rows in state.group_by(["flight"]):
        steps = np.diff(rows.sort("utc_ns")["utc_ns"].to_numpy())
        assert (steps == PERIOD).all(), flight
    roll, pitch, yaw = (state[c].drop_nulls().to_numpy() for c in ("roll", "pitch", "yaw"))
    assert np.abs(yaw).max() <= np.pi and np.abs(roll).max() < 1.0 and np.abs(pitch).max() < 1.0


def test_gap_flags_say_exactly_where_a_source_had_no_samples(views: Views) -> None:
    state = views.read("state")
    for flag, column in (
        ("gap_rpm", "rpm_1"),
        ("gap_imu", "acc_e"),
        ("gap_gnss", "pos_e"),
        ("gap_truth", "wind_true_e"),
    ):
        assert (state[flag] == state[column].is_null()).all(), flag
    assert (state["gap_wind_sonic_b"] == state["wind_e_sonic_b"].is_null()).all()
    # Station B stands only from 2022 on: on the 2021 flight its columns are null and flagged, not filled.
    first_day = state.filter(pl.col("flight").str.starts_with("2021-"))
    assert first_day.height and first_day["gap_wind_sonic_b"].all()
    rpm = views.read("rotors").filter(pl.col("source") == "rpm")
    for (flight,), rows in state.group_by(["flight"]):
        stamps = np.sort(rpm.filter(pl.col("flight") == flight)["utc_ns"].to_numpy())
        centre = rows["utc_ns"].to_numpy()
        inside = np.searchsorted(stamps, centre + PERIOD // 2) - np.searchsorted(stamps, centre - PERIOD // 2)
        np.testing.assert_array_equal(inside == 0, rows["gap_rpm"].to_numpy())


def test_rotor_means_are_the_mean_of_the_samples_in_each_interval(views: Views) -> None:
    flight = views.flight(0)
    state = views.read("state").filter(pl.col("flight") == flight).sort("utc_ns")
    rpm = views.read("rotors").filter((pl.col("flight") == flight) & (pl.col("source") == "rpm"))
    row = state.filter(~pl.col("gap_rpm")).row(5, named=True)
    inside = rpm.filter(
        (pl.col("utc_ns") >= row["utc_ns"] - PERIOD // 2) & (pl.col("utc_ns") < row["utc_ns"] + PERIOD // 2)
    )
    assert inside.height > 0
    np.testing.assert_allclose(row["rpm_2"], inside["rpm_2"].mean(), rtol=1e-12)


def test_flight_state_in_memory_is_the_stored_state(views: Views) -> None:
    flight = views.flight(-1)
    built = flight_state(
        _streams(views, flight),
        campaign=CAMPAIGN,
        flight=flight,
        stations=STATIONS,
        truth=read_truth(views.campaign / "truth" / "wind.parquet", flight),
    )
    assert built is not None
    stored = views.read("state").filter(pl.col("flight") == flight).sort("utc_ns").select(built.columns)
    assert built.columns == state_schema(list(STATIONS)).names
    assert built.equals(stored)


def _kahan(samples: np.ndarray) -> float:
    total, carry = -0.0, 0.0
    for value in samples:
        y = value - carry
        t = total + y
        carry = (t - total) - y
        total = t
    return total


def _plain(samples: np.ndarray) -> float:
    total = -0.0
    for value in samples:
        total += value
    return total


def test_interval_means_are_kahan_sums_in_time_order_to_the_bit(views: Views) -> None:
    # A parallel group-by adds partial sums in whatever order its pieces finish, which made two runs of the old
    # views differ in the last bits (benchmarks/RESULTS.md, issue 10). A 1 kHz signal of widely varying magnitudes
    # puts 250 samples in each interval, where any other summation (plain, pairwise, partial sums) changes bits.
    flight = views.flight(0)
    streams = _streams(views, flight)
    start = int(streams["imu"]["utc_ns"].min())
    stamps = start + np.arange(0, 30 * 1_000_000_000, 1_000_000, dtype=np.int64)
    rng = np.random.default_rng(7)
    truth = pl.DataFrame(
        {"utc_ns": stamps, **{name: rng.normal(size=stamps.size) * 10.0 ** rng.uniform(-6, 6, stamps.size)
                              for name in TRUTH_COLUMNS}}
    )  # fmt: skip
    state = flight_state(streams, campaign=CAMPAIGN, flight=flight, stations=STATIONS, truth=truth)
    assert state is not None
    interval = (stamps - state["utc_ns"][0] + PERIOD // 2) // PERIOD
    means = state["wind_true_u"].to_numpy()
    samples = truth["wind_u"].to_numpy()
    filled = [k for k in np.unique(interval) if 0 <= k < means.size]
    assert len(filled) > 100
    assert [means[k] for k in filled] == [_kahan(samples[interval == k]) / np.sum(interval == k) for k in filled]
    plain = [_plain(samples[interval == k]) / np.sum(interval == k) for k in filled]
    assert plain != [means[k] for k in filled]  # the order matters here: the check above can fail


def test_interval_sums_are_polars_in_memory_group_means() -> None:
    # The default campaign's export is byte-identical to the one the views made with polars' in-memory group-by
    # (benchmarks/compare_exports.py) because both take the same Kahan sums; a change in polars shows here.
    rng = np.random.default_rng(3)
    rows = 4000
    # 400 intervals of about ten rows, then ten of one row each holding -0.0 (a mean that must keep its sign).
    interval = np.concatenate([np.sort(rng.integers(0, 400, rows - 10)), np.arange(400, 410)])
    values = rng.normal(size=(rows, 2)) * 10.0 ** rng.uniform(-6, 6, (rows, 2))
    values[-10:] = -0.0
    valid = np.column_stack([rng.random(rows) > 0.1, np.ones(rows, bool)])
    with_nulls = pl.Series(np.where(valid[:, 0], values[:, 0], np.nan)).fill_nan(None)
    frame = pl.DataFrame({"k": interval, "a": with_nulls, "b": values[:, 1]})
    expected = (
        frame.lazy().group_by("k").agg(pl.col("a").mean(), pl.col("b").mean()).sort("k").collect(engine="in-memory")
    )
    sums, counts = interval_sums(interval, values, valid, 410)
    present = expected["k"].to_numpy()
    for j, name in enumerate(("a", "b")):
        mine = sums[present, j] / np.maximum(counts[present, j], 1)
        theirs = expected[name].fill_null(np.nan).to_numpy()
        both = counts[present, j] > 0
        np.testing.assert_array_equal(np.isnan(theirs), ~both)
        assert mine[both].tobytes() == theirs[both].tobytes(), name  # to the bit, the sign of zero included


def test_flight_state_is_the_same_to_the_bit_on_one_thread(views: Views, tmp_path: Path) -> None:
    # The stored state was built with polars' default thread pool; a child process with a pool of one builds it again.
    flight = views.flight(-1)
    child = textwrap.dedent(
        """
        import sys
        import polars as pl
        from windscope.views import STATE_STREAMS, flight_state, read_truth
        root, campaign_dir, campaign, flight, out, *stations = sys.argv[1:]
        streams = {
            name: pl.read_delta(f"{root}/tables/{name}").filter(pl.col("flight") == flight).select(columns)
            for name, columns in STATE_STREAMS.items()
        }
        truth = read_truth(f"{campaign_dir}/truth/wind.parquet", flight)
        state = flight_state(streams, campaign=campaign, flight=flight, stations=stations, truth=truth)
        state.write_parquet(out)
        print(pl.thread_pool_size())
        """
    )
    out = tmp_path / "state.parquet"
    env = {**os.environ, "POLARS_MAX_THREADS": "1"}
    arguments = [str(views.root), str(views.campaign), CAMPAIGN, flight, str(out), *STATIONS]
    done = subprocess.run(
        [sys.executable, "-c", child, *arguments], env=env, capture_output=True, text=True, check=True
    )
    assert done.stdout.split() == ["1"]
    stored = views.read("state").filter(pl.col("flight") == flight).sort("utc_ns")
    assert pl.read_parquet(out).equals(stored.select(pl.read_parquet(out).columns))


def test_flight_state_without_truth_or_rotors_flags_them_as_gaps(views: Views) -> None:
    flight = views.flight(0)
    streams = _streams(views, flight)
    del streams["rotors"]
    built = flight_state(streams, campaign=CAMPAIGN, flight=flight, stations=STATIONS, station_columns=["sonic_a"])
    assert built is not None and built.height > 0
    assert built["gap_rpm"].all() and built["rpm_1"].is_null().all()
    assert built["gap_truth"].all() and "wind_e_sonic_b" not in built.columns
    assert not built["gap_imu"].all()
    assert flight_state({}, campaign=CAMPAIGN, flight=flight, stations=STATIONS) is None


def test_position_source_is_the_most_accurate_then_the_longest() -> None:
    position = pl.DataFrame(
        {"source": ["ubx", "ubx", "ap", "ap", "ap", "rtk"], "h_acc": [0.5, 0.7, 0.6, 0.6, 0.6, None]}
    )
    # ubx and ap share a median h_acc of 0.6 m and ap has more rows; rtk, with no accuracy at all, ranks last.
    assert position_source(position) == "ap"
    assert position_source(position.filter(pl.col("source") != "ap")) == "ubx"
    assert position_source(position.clear()) is None

"""Wind observers on the default simulated campaign: GRU training time, batched inference, streaming latency.

Targets (issue 13): GRU training, 50 epochs on the rotated+reduced training set of the default campaign, at most
60 s on 2 cores (thesis: 324 s, MATLAB on a cluster); batched inference at most 1.3e-6 s per example (thesis table
5.3: LSTM 1.29e-4 s, ANN 1.75e-5 s, GPR 8.17e-4 s); streaming step latency p99 under 1 ms.

Usage: ``.venv/bin/python benchmarks/bench_models.py [--warehouse WH] [--epochs N] [--kinds KIND ...] [--quick]
[--repeats N]``
(default: simulate the default campaign, seed 1, or with ``--quick`` the quick one, ingest it and build its views in
a temporary warehouse first; none of that is timed. ``--warehouse`` is copied, never changed). Training time is the
fit alone (examples already loaded), with the thesis' settings (Adam, 1e-3 x0.2 every 10 epochs, batch 30, one
torch thread: the models' default, so runs are reproducible). Batched inference runs ``predict_windows`` on the
validation and test windows, in each precision the model offers (``windscope.models.inference.PRECISIONS``) on one
and on two threads (the estimators' ``workers``), with wall and process CPU time; beside it, the network module
itself as prediction ran it before (blocks of 1,024, one torch thread), and the difference in m/s between a model's
two precisions. Streaming feeds a test flight's rows one at a time to a
:class:`~windscope.models.streaming.StreamingEstimator` of the trained GRU. ``--kinds`` measures the batched
inference of those models only; without ``gru`` there is no GRU training, stateful or streaming figure.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl
import torch
from common import judged, load_average, parse_arguments, publish, timed

from windscope.models.config import ModelConfig
from windscope.models.data import learning_sets, read_flight
from windscope.models.gpr import GPREstimator
from windscope.models.inference import PRECISIONS
from windscope.models.networks import NetworkEstimator
from windscope.models.registry import TrainedModel
from windscope.models.streaming import StreamingEstimator
from windscope.models.training import fit
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import load_config
from windscope.store.ingest import ingest
from windscope.views import load_windows, materialise_views

TRAIN_TARGET_S = 60.0
THESIS_TRAIN_S = 324.0
INFERENCE_TARGET_US = 1.3
STREAM_P99_TARGET_MS = 1.0
STREAM_STEPS = 4000
INFERENCE_KINDS = ("gru", "lstm", "ann", "gpr", "constant_drag", "polynomial")


def _config(kind: str, epochs: int) -> ModelConfig:
    if kind in ("constant_drag", "polynomial"):
        return ModelConfig(kind=kind, scope="drag_airspeed")
    return ModelConfig(kind=kind, epochs=epochs)


def _wall_and_cpu(action: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall and process CPU seconds (every thread's) of repeated runs."""
    walls, cpus = [], []
    for _ in range(repeats):
        started, cpu = time.perf_counter(), time.process_time()
        action()
        walls.append(time.perf_counter() - started)
        cpus.append(time.process_time() - cpu)
    return statistics.median(walls), statistics.median(cpus)


def _module_outputs(estimator: NetworkEstimator, windows: np.ndarray) -> np.ndarray:
    """The network module itself in blocks of 1,024 windows (the prediction path before windscope.models.inference)."""
    x = estimator.scaled_inputs(windows)
    finite = torch.isfinite(x.sum(dim=(1, 2)))
    with torch.inference_mode():
        scaled = [estimator.net(x[i : i + 1024]) for i in range(0, x.shape[0], 1024)]
    result = np.full((x.shape[0], 2), np.nan)
    result[finite.numpy()] = estimator.normaliser.restore(torch.cat(scaled).double().numpy())[finite.numpy()]
    return result


def _flight_rows(model: TrainedModel, state: pl.DataFrame, features: pl.DataFrame) -> np.ndarray:
    """The model's columns at every state row (NaN where missing or on the ground), as ``predict`` sees them."""
    joined = state.sort("utc_ns").join(features.drop("campaign", "flight"), on="utc_ns", how="left")
    values = np.column_stack([joined[c].cast(pl.Float64).fill_null(np.nan).to_numpy() for c in model.columns])
    values[(~joined["airborne"].fill_null(True)).to_numpy()] = np.nan
    return values


def _segments(values: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of complete rows."""
    ok = np.isfinite(values).all(axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _stateful(model: TrainedModel, flights: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float, float, int]:
    """The recurrent network run once over each complete stretch of each flight (one step per estimate, carrying
    its state), all stretches as one batch; against the windowed estimates of the same rows after the first window.

    Returns seconds per estimate (encoding and network), the RMS and largest difference to the windowed estimates
    (m/s) and the number of estimates compared.
    """
    from windscope.models.encoding import encode_rows
    from windscope.models.networks import NetworkEstimator

    estimator = model.estimator
    assert isinstance(estimator, NetworkEstimator)
    net = estimator.net
    stretches = [(values[a:b], windowed[a:b]) for values, windowed in flights for a, b in _segments(values)]
    stretches = [(v, w) for v, w in stretches if v.shape[0] > model.window]
    longest = max(v.shape[0] for v, _ in stretches)

    def run() -> list[np.ndarray]:
        batch = np.zeros((len(stretches), longest, len(estimator.normaliser.names)), dtype=np.float32)
        for i, (values, _) in enumerate(stretches):
            encoded = encode_rows(values, model.config)
            batch[i, : values.shape[0]] = (encoded - estimator.normaliser.input_mean) / estimator.normaliser.input_std
        with torch.inference_mode():
            first, _ = net.first(torch.from_numpy(batch))
            second, _ = net.second(first)
            scaled = net.head(second).double().numpy()
        # The output after row r + 1 is the estimate at row r (T-1), as in the windows.
        return [estimator.normaliser.restore(scaled[i, 1 : v.shape[0]]) for i, (v, _) in enumerate(stretches)]

    run()  # warm-up
    timing = timed(run, 3)
    estimates = run()
    estimated = sum(v.shape[0] - 1 for v, _ in stretches)
    gaps = np.concatenate(
        [(est - w[:-1])[model.window - 2 :] for est, (_, w) in zip(estimates, stretches, strict=True)]
    )
    gaps = gaps[np.isfinite(gaps).all(axis=1)]
    return timing.median / estimated, float(np.sqrt(np.mean(gaps**2))), float(np.abs(gaps).max()), gaps.shape[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warehouse", type=Path, help="a warehouse with views of the default campaign (copied)")
    parser.add_argument("--epochs", type=int, help="GRU training epochs (default 50; --quick 2)")
    parser.add_argument(
        "--kinds",
        nargs="+",
        choices=INFERENCE_KINDS,
        default=list(INFERENCE_KINDS),
        metavar="KIND",
        help=f"models whose batched inference is measured (default all: {', '.join(INFERENCE_KINDS)}); "
        "without gru: no GRU training, stateful or streaming figures",
    )
    args = parse_arguments(parser, repeats=1, quick_repeats=1)
    epochs = args.epochs or (2 if args.quick else 50)
    with tempfile.TemporaryDirectory() as scratch_name:
        scratch = Path(scratch_name)
        warehouse = scratch / "warehouse"
        if args.warehouse is not None:
            shutil.copytree(args.warehouse, warehouse)
        else:
            campaign = scratch / "campaign"
            print(f"simulating the {'quick' if args.quick else 'default'} campaign (seed 1)...")
            simulate_campaign(campaign, load_config(None, quick=args.quick, seed=1))
            print("ingesting and building views...")
            ingest([campaign], str(warehouse))
            materialise_views(str(warehouse), cells=40 if args.quick else 300)
        load_at_start = load_average()
        gru_config = ModelConfig(kind="gru", epochs=epochs)
        train, validation, data = learning_sets(str(warehouse), gru_config)
        with_gru = "gru" in args.kinds
        if with_gru:
            print(f"training a GRU for {epochs} epochs on {train.size:,} examples...")
            runs, cpu_runs, models = [], [], []
            for _ in range(args.repeats):
                started, cpu = time.perf_counter(), time.process_time()
                estimator, history, _ = fit(gru_config, train, validation)
                runs.append(time.perf_counter() - started)
                cpu_runs.append(time.process_time() - cpu)
                models.append(TrainedModel(gru_config, estimator, data, history))
            train_s = statistics.median(runs)
            train_cpu_s = statistics.median(cpu_runs)
            gru = models[-1]
            best = min(r["validation_rmse"] for r in gru.history)

        inference: dict[str, float] = {}
        inference_cpu: dict[str, float] = {}
        differences: dict[str, tuple[float, float]] = {}
        reference: dict[str, tuple[float, float]] = {}
        examples = 0
        for kind in (k for k in INFERENCE_KINDS if k in args.kinds):
            config = _config(kind, 1)
            if kind == "gru":
                model = gru
            else:
                k_train, k_val, k_data = learning_sets(str(warehouse), config)
                model = TrainedModel(config, fit(config, k_train, k_val)[0], k_data)
            windows = np.concatenate(
                [load_windows(str(warehouse), list(config.columns), split=s)[0] for s in ("validation", "test")]
            )
            examples = windows.shape[0]
            estimator = model.estimator
            precisions = PRECISIONS.get(kind, ("float64",))
            outputs_by_precision = {}
            for precision in precisions:
                for workers in (1, 2):
                    if isinstance(estimator, NetworkEstimator | GPREstimator):
                        estimator.precision, estimator.workers = precision, workers
                    elif workers == 2:
                        continue  # the physics baselines are single numpy expressions, one thread
                    torch.set_num_threads(1)
                    model.predict_windows(windows[:256])  # warm-up: first-call allocations and TorchScript
                    wall, cpu = _wall_and_cpu(lambda m=model, w=windows: m.predict_windows(w), max(args.repeats, 3))
                    name = f"{kind}, {precision}, {workers} thread{'s' if workers > 1 else ''}"
                    inference[name], inference_cpu[name] = wall / examples, cpu / examples
                    print(f"{name}: {inference[name]:.3g} s per example wall, {inference_cpu[name]:.3g} CPU")
                outputs_by_precision[precision] = model.predict_windows(windows)
            if len(precisions) > 1:
                default, other = outputs_by_precision[precisions[0]], outputs_by_precision[precisions[1]]
                gap = (other - default)[np.isfinite(default).all(axis=1)]
                differences[f"{kind}: {precisions[1]} vs {precisions[0]}"] = (
                    float(np.sqrt(np.mean(gap**2))),
                    float(np.abs(gap).max()),
                )
            if isinstance(estimator, NetworkEstimator | GPREstimator):
                estimator.precision, estimator.workers = precisions[0], None
            if isinstance(estimator, NetworkEstimator):
                # The module itself (nn.GRU, nn.LSTM, nn.Sequential) as predict_windows ran it before the batched
                # paths: blocks of 1,024, one torch thread, side by side with the rows above.
                torch.set_num_threads(1)
                wall, cpu = _wall_and_cpu(lambda e=estimator, w=windows: _module_outputs(e, w), max(args.repeats, 3))
                reference[kind] = (wall / examples, cpu / examples)

        if with_gru:
            sequences = []
            for name in data["test_flights"]:
                c, f = name.split("/", 1)
                flight_state, flight_features = read_flight(str(warehouse), c, f)
                windowed = gru.predict(flight_state, flight_features).select("wind_e", "wind_n").to_numpy()
                sequences.append((_flight_rows(gru, flight_state, flight_features), windowed.astype(np.float64)))
            torch.set_num_threads(1)
            stateful_s, stateful_rms, stateful_max, stateful_n = _stateful(gru, sequences)
            print(f"stateful GRU: {stateful_s:.3g} s per estimate; {stateful_rms:.3f} m/s RMS from the windowed ones")

            test_flight = data["test_flights"][0].split("/", 1)
            state, features = read_flight(str(warehouse), test_flight[0], test_flight[1])
            rows = state.join(features.drop("campaign", "flight"), on="utc_ns").sort("utc_ns").to_dicts()
            stream = StreamingEstimator(gru)
            latencies, cpu_latencies = [], []
            for i in range(STREAM_STEPS):
                row = rows[i % len(rows)]
                started, cpu = time.perf_counter(), time.thread_time()
                stream.update(row)
                latencies.append(time.perf_counter() - started)
                cpu_latencies.append(time.thread_time() - cpu)
            steady = np.asarray(latencies[50:]) * 1e3
            p50, p99 = float(np.percentile(steady, 50)), float(np.percentile(steady, 99))
            cpu_p99 = float(np.percentile(np.asarray(cpu_latencies[50:]) * 1e3, 99))
    quick = args.quick
    training = (
        [
            judged(
                f"GRU training, {epochs} epochs, rotated+reduced examples ({train.size:,})",
                train_s,
                "s",
                op="<=",
                target=TRAIN_TARGET_S,
                quick=quick or epochs != 50,
            ),
            # Training runs on two threads (each mini-batch in halves, validation beside the next epoch), so its CPU
            # time is the work of both cores, not a wall time: the target is judged on the wall time above.
            judged("GRU training, process CPU time (both threads)", train_cpu_s, "s"),
            judged("GRU training speed-up over the thesis' 324 s (wall)", THESIS_TRAIN_S / train_s * epochs / 50, "x"),
        ]
        if with_gru
        else []
    )
    streaming = (
        [
            judged(
                "stateful GRU over whole flights, per estimate (one step each; not the windowed estimator, see below)",
                stateful_s * 1e6,
                "µs",
                op="<=",
                target=INFERENCE_TARGET_US,
                quick=quick,
            ),
            judged("stateful GRU vs windowed GRU estimates, RMS difference", stateful_rms, "m/s"),
            judged("streaming step latency p50 (GRU)", p50, "ms"),
            judged("streaming step latency p99 (GRU)", p99, "ms", op="<", target=STREAM_P99_TARGET_MS, quick=quick),
            judged("streaming step CPU time p99 (GRU; no waiting for a core)", cpu_p99, "ms"),
        ]
        if with_gru
        else []
    )
    figures = [
        *training,
        *(
            judged(
                f"batched inference per example (wall), {name}",
                seconds * 1e6,
                "µs",
                op="<=",
                target=INFERENCE_TARGET_US,
                quick=quick,
            )
            for name, seconds in inference.items()
        ),
        *(
            judged(f"batched inference CPU time per example (all threads), {name}", seconds * 1e6, "µs")
            for name, seconds in inference_cpu.items()
        ),
        *(
            judged(f"the module itself ({kind}, blocks of 1,024, 1 thread; the path before), {what}", value * 1e6, "µs")
            for kind, (wall, cpu) in reference.items()
            for what, value in (("wall", wall), ("CPU", cpu))
        ),
        *(
            judged(f"{kind} speed-up over the module, {PRECISIONS[kind][0]}, {threads} (wall)", ratio, "x")
            for kind, (wall, _) in reference.items()
            for threads, ratio in (
                ("1 thread", wall / inference[f"{kind}, {PRECISIONS[kind][0]}, 1 thread"]),
                ("2 threads", wall / inference[f"{kind}, {PRECISIONS[kind][0]}, 2 threads"]),
            )
        ),
        *(
            judged(f"difference {name}, {what} (validation+test windows)", value, "m/s")
            for name, (rms, largest) in differences.items()
            for what, value in (("RMS", rms), ("largest", largest))
        ),
        *streaming,
    ]
    gru_lines = (
        [
            f"- GRU: best validation RMSE against the reference {best:.3f} m/s after {len(gru.history)} epochs; "
            f"training runs {', '.join(f'{r:.1f}' for r in runs)} s wall, "
            f"{', '.join(f'{r:.1f}' for r in cpu_runs)} s CPU (two threads: mini-batch halves and the validation "
            "beside the next epoch; fused Adam). On a machine shared by other jobs the wall time includes waiting "
            "for a core; the CPU time does not.",
        ]
        if with_gru
        else []
    )
    stream_lines = (
        [
            f"- Stateful GRU: the network run once over every complete stretch of the {len(sequences)} test flights "
            f"({stateful_n:,} estimates compared), all stretches in one batch, state carried from the stretch's start: "
            f"RMS {stateful_rms:.3f} m/s, largest {stateful_max:.3f} m/s from the windowed estimates of the same rows. "
            "The network learned from 10-row windows started from a zero state; carried over a whole flight its state "
            "is not what it was trained on, so this is a different estimator, not a faster way to the same numbers.",
            f"- Streaming: {STREAM_STEPS} updates of a StreamingEstimator (TorchScript-traced GRU, one thread, a "
            "preallocated ring buffer), first 50 left out; each update is one window of 10 samples through the "
            "network.",
        ]
        if with_gru
        else []
    )
    details = "\n".join(
        [
            f"- Input: {'quick' if quick else 'default'} campaign, seed 1; training {train.size:,} examples, "
            f"validation {validation.size:,}; inference on {examples:,} validation+test windows.",
            *gru_lines,
            "- Thesis table 5.3 (MATLAB): LSTM 1.29e-4 s, ANN 1.75e-5 s, GPR 8.17e-4 s per example. A GRU "
            "of 90 and 48 units over a 10-step window is ~0.9 MFLOP per example (the LSTM ~1.2), so 1.3e-6 s on 2 "
            "cores needs ~350 GFLOP/s per core in the products alone; float32 products of these shapes run at "
            "40-110 GFLOP/s per core here, bfloat16 (AMX) at 100-450. The GPR's mean is 2,000 kernel values (a "
            "logarithm and an exponential each) and a 2,000 x 2 product per example.",
            "- Rows: `kind, precision, N threads` is `predict_windows` with the estimator's `precision` and "
            "`workers` = N (the outputs are the same for any N). CPU time counts every thread of the process; on a "
            "shared machine the wall time also counts waiting for a core.",
            *stream_lines,
            "- Command: `.venv/bin/python benchmarks/bench_models.py"
            + ("" if args.kinds == list(INFERENCE_KINDS) else f" --kinds {' '.join(args.kinds)}")
            + (" --quick`" if quick else "`"),
        ]
    )
    title = "Wind observers (train, batched inference, streaming)" if with_gru else "Wind observers (batched inference)"
    publish(args, title, figures, details, load_at_start)


if __name__ == "__main__":
    main()

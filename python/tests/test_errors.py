"""Error paths (Python exceptions with the CLI's messages, never a panic), Ctrl-C, the GIL
released during runs, progress callbacks."""

import os
import signal
import threading
import time

import polars as pl
import pytest

import hevsweep as hs


@pytest.fixture()
def base(repo):
    return hs.Design.load(repo / "designs" / "renegade_4xe.toml")


def test_exceptions_are_the_builtin_kinds():
    assert issubclass(hs.InputError, ValueError)
    assert issubclass(hs.UsageError, ValueError)
    assert issubclass(hs.OutputError, OSError)
    assert issubclass(hs.DeviceError, RuntimeError)
    assert issubclass(hs.InternalError, RuntimeError)


def test_missing_design_names_the_file(tmp_path):
    with pytest.raises(hs.InputError, match="nothing.toml: cannot read design"):
        hs.Design.load(tmp_path / "nothing.toml")


def test_design_errors_name_file_and_field(tmp_path, cli, repo):
    bad = tmp_path / "bad.toml"
    bad.write_text(f'base = "{repo / "designs" / "renegade_4xe.toml"}"\n[battery]\nn_series = -3\n')
    with pytest.raises(hs.InputError) as e:
        hs.Design.load(bad)
    theirs = cli("run", bad, "--out", tmp_path / "o", check=False)
    assert theirs.returncode != 0
    assert str(e.value) in theirs.stderr
    assert "bad.toml" in str(e.value) and "n_series" in str(e.value)


def test_unknown_override_key(base):
    with pytest.raises(hs.UsageError, match="battery.n_cells: not a design key"):
        base.with_(**{"battery.n_cells": 3})


def test_override_value_checked_as_the_file(base):
    with pytest.raises(hs.InputError, match="n_parallel"):
        base.with_(**{"battery.n_parallel": 0})
    # Seventeen gears: refused when the design is read, not a panic in the step.
    with pytest.raises(hs.InputError, match="gear_ratios"):
        base.with_(**{"gearbox.gear_ratios": [3.0 - 0.1 * k for k in range(17)]})


def test_bad_variants(base):
    with pytest.raises(hs.InputError, match=r"variants\[1\] \(variant1\): battery.n_series"):
        hs.run(base, variants={"battery.n_series": [96, 95.5]}, backend="cpu")
    with pytest.raises(hs.InputError, match="engine.fuel_map is shared by all variants"):
        hs.run(base, variants={"engine.fuel_map": [1.0]}, backend="cpu")
    with pytest.raises(hs.UsageError, match="not a number"):
        hs.run(base, variants={"battery.n_series": ["many"]}, backend="cpu")
    with pytest.raises(hs.UsageError, match="expected a DataFrame"):
        hs.run(base, variants=[1, 2, 3], backend="cpu")


def test_bad_arguments(base, repo):
    with pytest.raises(hs.UsageError, match='backend="tpu": expected one of auto, cpu, gpu'):
        hs.run(base, backend="tpu")
    with pytest.raises(hs.UsageError, match="procedure"):
        hs.run(base, procedure="nedc")
    with pytest.raises(hs.UsageError, match="soc_points"):
        hs.run(base, controller="dp", soc_points=2, backend="cpu")
    with pytest.raises(hs.InputError, match="charge-sustaining only"):
        hs.run(base, controller="dp", procedure="wltp", backend="cpu")
    with pytest.raises(hs.InputError, match="nope.csv"):
        hs.run(base, cycles=[repo / "nope.csv"], backend="cpu")
    with pytest.raises(hs.UsageError, match="km must be a distance"):
        hs.uf(-1.0)
    with pytest.raises(hs.UsageError, match="c-rate must be a number > 0"):
        hs.aging(0.0, 25.0)
    with pytest.raises(hs.UsageError, match="--variant 5"):
        hs.trace(base, variant=5, backend="cpu")
    with pytest.raises(hs.UsageError, match="objectives"):
        hs.sweep(repo / "designs" / "pack_sizing_cs.toml", objectives=["fuel_g:lowest"], limit=2)


def test_aging_outside_the_fit_warns():
    with pytest.warns(UserWarning, match="outside"):
        hs.aging(1.0, 80.0)


def test_finished_study_is_not_replaced_without_force(repo, tmp_path):
    design = repo / "designs" / "pack_sizing_cs.toml"
    first = hs.sweep(design, out=tmp_path / "s", limit=3, backend="cpu", format="both")
    before = (first.out / "results.csv").read_bytes()
    with pytest.raises(hs.UsageError, match="finished run"):
        hs.sweep(design, out=tmp_path / "s", limit=4, backend="cpu")
    assert (first.out / "results.csv").read_bytes() == before
    again = hs.sweep(design, out=tmp_path / "s", limit=4, backend="cpu", force=True, format="both")
    assert again.summary["counts"]["run"] == 4


def test_callback_exception_stops_the_run(base):
    calls = []

    def stop(done, total, message):
        calls.append((done, total, message))
        if done > 0:
            raise RuntimeError("enough")

    with pytest.raises(RuntimeError, match="enough"):
        hs.run(base, variants={"battery.n_parallel": [8 + k % 8 for k in range(64)]},
               backend="cpu", progress=stop, chunk=4)
    # It stopped at a chunk boundary, long before the 64 variants ran.
    assert calls and calls[-1][0] < 64 and calls[-1][1] == 64


def test_progress_reaches_the_total(base):
    seen = []
    hs.run(base, variants={"battery.n_parallel": [8, 10, 12, 14, 16]}, backend="cpu",
           progress=lambda d, t, m: seen.append((d, t)), chunk=2)
    assert seen[-1] == (5, 5)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)


def test_interrupted_study_resumes_to_the_same_results(repo, tmp_path):
    """A KeyboardInterrupt (from the callback here, as Ctrl-C raises it) keeps the finished
    batches; resume=True completes the study, byte for byte as an uninterrupted run."""
    design = repo / "designs" / "pack_sizing_cs.toml"

    def interrupt(done, total, message):
        if done >= 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt, match=r"resume=True\) continues"):
        hs.sweep(design, out=tmp_path / "s", limit=60, batch_size=2, device_batch=2,
                 format="both", backend="cpu", progress=interrupt)
    assert (tmp_path / "s" / "results.partial.csv").exists()
    assert not (tmp_path / "s" / "results.csv").exists()
    done = hs.sweep(design, out=tmp_path / "s", limit=60, batch_size=2, device_batch=2,
                    format="both", backend="cpu", resume=True)
    whole = hs.sweep(design, out=tmp_path / "w", limit=60, batch_size=2, format="both",
                     backend="cpu")
    assert (done.out / "results.csv").read_bytes() == (whole.out / "results.csv").read_bytes()
    assert done.summary["timings"]["resumed_batches"] >= 1


def test_sigint_interrupts_a_long_run(base):
    """Ctrl-C (SIGINT to the process) during a run raises KeyboardInterrupt promptly."""
    many = {"battery.n_parallel": [6 + k % 12 for k in range(20000)]}
    timer = threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    t0 = time.monotonic()
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            hs.run(base, variants=many, backend="cpu", chunk=16)
    finally:
        timer.cancel()
    # 20000 variants take minutes; the interrupt lands within a chunk or two.
    assert time.monotonic() - t0 < 30


def test_the_gil_is_released_during_a_run(base):
    """Another Python thread runs while a simulation is under way."""
    ticks = []
    result = {}

    def work():
        t0 = time.monotonic()
        result["df"] = hs.run(base, variants={"battery.n_parallel": [6 + k % 12 for k in range(240)]},
                              backend="cpu")
        result["span"] = (t0, time.monotonic())

    t = threading.Thread(target=work)
    t.start()
    while t.is_alive():
        ticks.append(time.monotonic())
        time.sleep(0.005)
    t.join()
    assert result["df"].height == 240
    # This thread kept ticking through the run: at least a quarter of the 5 ms ticks its span holds
    # (a held GIL would leave none), and the run long enough for that to mean something.
    t0, t1 = result["span"]
    during = [x for x in ticks if t0 <= x <= t1]
    assert t1 - t0 > 0.1, t1 - t0
    assert len(during) >= 0.25 * (t1 - t0) / 0.005, (len(during), t1 - t0)

"""Each call of the Python package against the CLI's own output for the same design: the same
numbers to the byte (typed Arrow/Parquet values compared for equality, files compared as bytes)."""

import json
import math

import polars as pl
import pytest

import hevsweep as hs
from hevsweep import _native


def typed_csv(path) -> pl.DataFrame:
    """A results CSV file typed as its Parquet file is (the library's own reading of it)."""
    return pl.from_arrow(__import__("pyarrow").record_batch(_native.read_table(str(path))))


def test_run_list_design_matches_cli(cli, variants_design, tmp_path):
    out = tmp_path / "cli"
    cli("run", variants_design, "--out", out, "--format", "both", "--backend", "cpu")
    df = hs.run(variants_design, backend="cpu")
    ours = df.drop("on_front")
    assert ours.equals(pl.read_parquet(out / "results.parquet"))
    assert ours.equals(typed_csv(out / "results.csv"))
    assert df["name"].to_list() == ["small", "base", "large"]
    # Integers stay integers: results.csv writes n_series as 96.0, the frame holds 96.
    assert df.schema["n_series"] == pl.Int64 and df["n_series"].to_list() == [96, 120, 128]


def test_run_variants_frame_equals_the_listed_design(cli, variants_design, repo, tmp_path):
    """Variants given as a DataFrame over the base design are the [[variants]] list's rows."""
    frame = pl.DataFrame(
        {
            "name": ["small", "base", "large"],
            "battery.n_series": [96, 120, 128],
            "battery.n_parallel": [8, 12, 14],
            "ecms.alpha_g_per_ah": [0.0, 0.0, 100.0],
        }
    )
    base = hs.Design.load(repo / "designs" / "renegade_4xe.toml")
    assert base["battery.n_series"] == 120 and base["battery.n_parallel"] == 12
    df = hs.run(base, variants=frame, backend="cpu")
    listed = hs.run(variants_design, backend="cpu")
    keys = ["battery.n_series", "battery.n_parallel", "ecms.alpha_g_per_ah"]
    assert df.drop(keys).equals(listed)
    # The swept keys under their design-key names, integers as integers.
    assert df.schema["battery.n_series"] == pl.Int64
    assert df.schema["ecms.alpha_g_per_ah"] == pl.Float64
    assert df["battery.n_parallel"].to_list() == [8, 12, 14]
    # pandas in, pandas out.
    pdf = frame.to_pandas()
    again = hs.run(base, variants=pdf, backend="cpu")
    assert again.equals(df)
    assert again.to_pandas()["fuel_g"].tolist() == df["fuel_g"].to_list()


def test_run_several_cycles_is_cycle_major_as_the_cli(cli, variants_design, repo, tmp_path):
    cycles = [repo / "cycles" / "udds.csv", repo / "cycles" / "hwfet.csv"]
    out = tmp_path / "cli"
    cli("run", variants_design, "--out", out, "--format", "parquet", "--backend", "cpu",
        "--cycle", cycles[0], "--cycle", cycles[1])
    # Chunks of one variant: the rows are reassembled in the CLI's order.
    df = hs.run(variants_design, cycles=cycles, backend="cpu", chunk=1)
    assert df.drop("on_front").equals(pl.read_parquet(out / "results.parquet"))
    assert df["cycle"].to_list() == ["udds"] * 3 + ["hwfet"] * 3
    # The front is taken within each cycle: each cycle has one.
    for c in ("udds", "hwfet"):
        assert df.filter(pl.col("cycle") == c)["on_front"].any()


def test_run_wltp_matches_cli(cli, variants_design, tmp_path):
    out = tmp_path / "cli"
    cli("run", variants_design, "--out", out, "--format", "parquet", "--backend", "cpu",
        "--procedure", "wltp", "--limit", "2")
    two = hs.Design(variants_design)
    df = hs.run(two, procedure="wltp", backend="cpu", variants=None, chunk=1)
    cli_rows = pl.read_parquet(out / "results.parquet")
    assert df.drop("on_front").head(2).equals(cli_rows)
    assert {"eaer_km", "co2_weighted_g_per_km", "years_to_eol", "calibrated"} <= set(df.columns)
    assert df.schema["calibrated"] == pl.Boolean


def test_run_dp_matches_cli(cli, variants_design, tmp_path):
    out = tmp_path / "cli"
    cli("run", variants_design, "--out", out, "--format", "parquet", "--backend", "cpu",
        "--controller", "dp", "--soc-points", "41", "--limit", "1")
    d = hs.Design(variants_design).with_(**{"procedure.kind": "single"})
    df = hs.run(d, variants={"name": ["small"], "battery.n_series": [96], "battery.n_parallel": [8]},
                controller="dp", soc_points=41, backend="cpu")
    keys = ["battery.n_series", "battery.n_parallel"]
    assert df.drop(keys + ["on_front"]).equals(pl.read_parquet(out / "results.parquet"))


def test_sweep_matches_cli_to_the_byte(cli, repo, tmp_path):
    design = repo / "designs" / "pack_sizing_cs.toml"
    out_cli, out_py = tmp_path / "cli", tmp_path / "py"
    cli("sweep", design, "--out", out_cli, "--limit", "12", "--batch-size", "5",
        "--format", "both", "--backend", "cpu", "--quiet")
    study = hs.sweep(design, out=out_py, limit=12, batch_size=5, format="both", backend="cpu")
    for f in ("results.csv", "pareto.csv", "pareto.svg"):
        assert (out_py / f).read_bytes() == (out_cli / f).read_bytes(), f
    assert study.summary["counts"]["run"] == 12
    assert study.summary == json.loads((out_py / "summary.json").read_text())
    front = study.results.filter(pl.col("on_front"))
    assert front.height == study.front.height == study.summary["counts"]["on_front"]
    assert study.front.equals(pl.read_parquet(out_cli / "pareto.parquet"))
    assert study.results.drop("on_front").equals(pl.read_parquet(out_cli / "results.parquet"))


def test_parquet_round_trip_against_csv(repo, tmp_path):
    """A study's results.parquet holds the CSV's values typed, and reads back as its text."""
    study = hs.sweep(repo / "designs" / "pack_sizing_cs.toml", out=tmp_path / "s", limit=9,
                     format="both", backend="cpu")
    pq = pl.read_parquet(study.out / "results.parquet")
    assert pq.equals(typed_csv(study.out / "results.csv"))
    assert _native.parquet_as_csv(str(study.out / "results.parquet")) == (
        study.out / "results.csv").read_text()
    assert pq.schema["variant"] == pl.Int64 and pq.schema["fuel_g"] == pl.Float64
    assert pq.schema["calibrated"] == pl.Boolean or pq["calibrated"].null_count() == pq.height
    # The lazy scan reads the same rows, a filter pushed into the reading.
    lazy = study.scan().filter(pl.col("n_parallel") >= 12).collect()
    assert lazy.equals(pq.filter(pl.col("n_parallel") >= 12))
    assert study.results.drop("on_front").equals(pq)


def test_sweep_temporary_folder_and_csv_reading(repo):
    study = hs.sweep(repo / "designs" / "pack_sizing_cs.toml", limit=4, format="csv", backend="cpu")
    out = study.out
    assert (out / "results.csv").exists() and not (out / "results.parquet").exists()
    df = study.results
    assert df.height == 4 and df.schema["n_series"] == pl.Int64
    del study, df
    import gc

    gc.collect()
    assert not out.exists()


def test_run_on_a_sweep_design_runs_its_study(repo):
    d = hs.Design(repo / "designs" / "pack_sizing_cs.toml").with_(
        **{"sweep.sampling": "random", "sweep.samples": 5})
    df = hs.run(d, backend="cpu")
    assert 1 <= df.height <= 5 and df["on_front"].any()
    assert df.equals(hs.sweep(d, backend="cpu").results)


def test_shards_merge_to_the_unsharded_run(repo, tmp_path):
    design = repo / "designs" / "pack_sizing_cs.toml"
    whole = hs.sweep(design, out=tmp_path / "whole", limit=10, format="both", backend="cpu")
    parts = [
        hs.sweep(design, out=tmp_path / f"part{k}", shard=f"{k}/2", limit=10, format="parquet",
                 backend="cpu")
        for k in range(2)
    ]
    merged = hs.merge([p.out for p in parts], tmp_path / "merged")
    assert merged.results.equals(whole.results)
    assert _native.parquet_as_csv(str(merged.out / "results.parquet")) == (
        whole.out / "results.csv").read_text()


def test_trace_matches_cli(cli, repo, tmp_path):
    design = repo / "designs" / "renegade_4xe.toml"
    cli("trace", design, "--out", tmp_path / "t.csv", "--backend", "cpu")
    steps, row, note = hs.trace(design, backend="cpu", with_row=True)
    theirs = pl.read_csv(tmp_path / "t.csv", infer_schema_length=None)
    assert steps.columns == theirs.columns
    for c in steps.columns:
        a, b = steps[c], theirs[c]
        if steps.schema[c] == pl.Boolean:
            assert a.to_list() == b.to_list(), c
        else:
            assert a.cast(pl.Float64).to_list() == b.cast(pl.Float64).to_list(), c
    assert steps.schema["gear"] == pl.Int64 and steps.schema["unmet"] == pl.Boolean
    assert note is None and row["fuel_g"][0] == pytest.approx(steps["mdot_gps"].dot(steps["dt_s"]), rel=1e-9)


def test_trace_wltp_is_the_charge_depleting_test(repo):
    steps, row, note = hs.trace(repo / "designs" / "renegade_4xe.toml", procedure="wltp",
                                backend="cpu", with_row=True)
    assert note.startswith("trace: the charge-depleting test")
    # Whole cycles of the WLTC (1800 s each) back to back.
    assert steps.height > 2 * 1800 and steps["t_s"][-1] >= 2 * 1800 - 1
    # It starts full and runs down: the SoC falls over the test.
    assert steps["soc"][0] > steps["soc"][-1]


def test_keys_match_cli(cli):
    theirs = json.loads(cli("keys", "--json").stdout)
    ours = hs.keys()
    assert ours.to_dicts() == theirs
    assert "battery.n_parallel" in ours["key"].to_list()


def test_tools_match_cli(cli, repo):
    assert hs.uf(37.5) == json.loads(cli("uf", "--km", "37.5", "--json").stdout)["uf"]
    assert hs.uf(37.5, dn_km=2200) == json.loads(
        cli("uf", "--km", "37.5", "--dn-km", "2200", "--json").stdout)["uf"]
    design = repo / "designs" / "renegade_4xe.toml"
    theirs = json.loads(cli("cell", design, "--c-rate", "2", "--json").stdout)
    assert hs.cell(design, 2.0) == theirs
    a = hs.aging(2.0, 35.0)
    text = cli("aging", "--c-rate", "2", "--temp-c", "35").stdout
    assert f"{a['gamma_ah']:.1f} Ah" in text and f"{a['severity']:.4f}" in text
    # Hand check: one equivalent full cycle moves twice the capacity.
    assert a["equivalent_full_cycles"] == pytest.approx(a["gamma_ah"] / (2 * 2.3))


def test_front_by_hand():
    df = pl.DataFrame({
        "fuel_g": [1.0, 2.0, 3.0, 2.5, float("nan")],
        "cycles_to_eol": [1.0, 3.0, 4.0, 2.0, 9.0],
        "unmet_steps": [0, 0, 0, 0, 0],
    })
    # (2.5, 2) is dominated by (2, 3); the NaN row is off the front.
    assert hs.front(df, ["fuel_g:min", "cycles_to_eol:max"]).to_list() == [True, True, True, False, False]
    assert math.isnan(df["fuel_g"][4])

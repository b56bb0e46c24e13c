"""pymoo's NSGA-II on the PHEV pack-sizing study, each generation one batch of ``hevsweep.run``.

The decision variables are designs/pack_sizing.toml's axes: cells in series (96 to 136: the
300-450 V window of the study keeps these), strings in parallel (6 to 18), the rear final
drive (9 to 12) and the aging weight alpha (0 to 300 g/Ah). The objectives are the study's:
UF-weighted CO2 (min), years to end of life (max) and pack energy (min). The study's limits are
pymoo constraints on the results: pack energy 4 to 20 kWh, test mass at most 2000 kg, the four
performance limits, a calibrated charge-sustaining s and a followed trace.

    python examples/nsga2_pack_sizing.py [--backend cpu|gpu] [--pop 40] [--gens 6]

prints the hypervolume of NSGA-II's front after pop x gens evaluations, of a grid with as many
points, and of the study's full grid (docs/OPTIMISER.md records a run).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import polars as pl
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.problem import Problem
from pymoo.core.repair import Repair
from pymoo.indicators.hv import HV
from pymoo.optimize import minimize

import hevsweep as hs

DESIGN = Path(__file__).resolve().parents[1] / "designs" / "pack_sizing.toml"

KEYS = [
    "battery.n_series",
    "battery.n_parallel",
    "machine.rear_final_drive_ratio",
    "ecms.alpha_g_per_ah",
]
LOWER = np.array([96.0, 6.0, 9.0, 0.0])
UPPER = np.array([136.0, 18.0, 12.0, 300.0])
OBJECTIVES = ["co2_weighted_g_per_km:min", "years_to_eol:max", "pack_kwh:min"]

#: The study's [sweep.constraints] on results, as (column, bound, sense): g <= 0 is feasible.
LIMITS = [
    ("pack_kwh", 4.0, "min"),
    ("pack_kwh", 20.0, "max"),
    ("mass_kg", 2000.0, "max"),
    ("t_0_100_s", 8.0, "max"),
    ("ev_top_speed_kmh", 130.0, "min"),
    ("pack_power_kw_at_soc_min", 44.0, "min"),
    ("max_launch_grade_pct", 30.0, "min"),
]


class WholeCells(Repair):
    """Cells in series and strings in parallel are whole numbers."""

    def _do(self, problem, X, **kwargs):
        X[:, :2] = np.round(X[:, :2])
        return X


def objectives_of(df: pl.DataFrame) -> np.ndarray:
    """pymoo minimises: years to end of life enters negated."""
    return np.column_stack(
        [df["co2_weighted_g_per_km"].to_numpy(), -df["years_to_eol"].to_numpy(), df["pack_kwh"].to_numpy()]
    )


def constraints_of(df: pl.DataFrame) -> np.ndarray:
    cols = []
    for column, bound, sense in LIMITS:
        x = df[column].to_numpy()
        cols.append(bound - x if sense == "min" else x - bound)
    cols.append(df["unmet_steps"].to_numpy().astype(float))
    cols.append(np.where(df["calibrated"].fill_null(False).to_numpy(), 0.0, 1.0))
    G = np.column_stack(cols)
    return np.where(np.isfinite(G), G, 1e9)


class PackSizing(Problem):
    """The study as a vectorised problem: one ``hevsweep.run`` per population."""

    def __init__(self, backend: str = "cpu"):
        super().__init__(n_var=4, n_obj=3, n_ieq_constr=len(LIMITS) + 2, xl=LOWER, xu=UPPER)
        self.design = hs.Design.load(DESIGN)
        self.backend = backend
        self.batches: list[int] = []
        self.rows: list[pl.DataFrame] = []

    def _evaluate(self, X, out, *args, **kwargs):
        variants = pl.DataFrame({k: X[:, j] for j, k in enumerate(KEYS)}).with_columns(
            pl.col(KEYS[0]).round().cast(pl.Int64), pl.col(KEYS[1]).round().cast(pl.Int64)
        )
        df = hs.run(self.design, variants=variants, backend=self.backend)
        self.batches.append(df.height)
        self.rows.append(df)
        F = objectives_of(df)
        out["F"] = np.where(np.isfinite(F), F, 1e9)
        out["G"] = constraints_of(df)


def nsga2(pop: int, gens: int, backend: str = "cpu", seed: int = 1):
    """NSGA-II for ``gens`` generations of ``pop``: its feasible front's objectives (pymoo's
    signs), the problem (its batches) and the wall time."""
    problem = PackSizing(backend)
    t0 = time.perf_counter()
    res = minimize(
        problem,
        NSGA2(pop_size=pop, repair=WholeCells(), eliminate_duplicates=True),
        ("n_gen", gens),
        seed=seed,
        verbose=False,
    )
    wall = time.perf_counter() - t0
    F = np.empty((0, 3)) if res.F is None else np.atleast_2d(res.F)
    return F, problem, wall


def grid_axes(n_series: int, n_parallel: int, n_drive: int, n_alpha: int) -> dict:
    """A regular grid over the same box, as [sweep.axes] lists."""
    lin = lambda a, b, n: [float(x) for x in np.linspace(a, b, n)]
    return {
        "battery.n_series": [int(round(x)) for x in lin(96, 136, n_series)],
        "battery.n_parallel": [int(round(x)) for x in lin(6, 18, n_parallel)],
        "machine.rear_final_drive_ratio": lin(9, 12, n_drive),
        "ecms.alpha_g_per_ah": lin(0, 300, n_alpha),
    }


def grid_front(axes: dict | None, backend: str = "cpu"):
    """The study's front (pymoo's signs) over a grid (None: the study's own), its enumerated
    points and the wall time."""
    design = hs.Design.load(DESIGN)
    if axes is not None:
        design = design.with_(**{"sweep.axes": axes})
    t0 = time.perf_counter()
    study = hs.sweep(design, backend=backend)
    wall = time.perf_counter() - t0
    return objectives_of(study.front), study.summary["counts"]["enumerated"], wall


def hypervolume(F: np.ndarray, ideal: np.ndarray, nadir: np.ndarray) -> float:
    """The hypervolume of a front normalised to the box [ideal, nadir] (a reference front's),
    against the reference point 1.1 on each axis: 1.331 is the whole box and its margin."""
    if len(F) == 0:
        return 0.0
    Z = (F - ideal) / (nadir - ideal)
    return float(HV(ref_point=np.full(3, 1.1))(Z))


def compare(pop: int, gens: int, backend: str, coarse: tuple) -> list:
    """NSGA-II after pop x gens evaluations, the coarse grid and the full grid: rows of
    (method, evaluations, front size, hypervolume, wall s)."""
    full_F, full_n, full_wall = grid_front(None, backend)
    ideal, nadir = full_F.min(axis=0), full_F.max(axis=0)
    F, problem, wall = nsga2(pop, gens, backend)
    coarse_F, coarse_n, coarse_wall = grid_front(grid_axes(*coarse), backend)
    return [
        ("NSGA-II", sum(problem.batches), len(F), hypervolume(F, ideal, nadir), wall),
        ("grid " + "x".join(map(str, coarse)), coarse_n, len(coarse_F), hypervolume(coarse_F, ideal, nadir), coarse_wall),
        ("study grid (7x7x4x4)", full_n, len(full_F), hypervolume(full_F, ideal, nadir), full_wall),
    ]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="cpu", choices=["cpu", "gpu", "auto"])
    ap.add_argument("--pop", type=int, default=40)
    ap.add_argument("--gens", type=int, default=6)
    ap.add_argument("--coarse", default="5,4,4,3", help="values per axis of the grid of as many points")
    a = ap.parse_args()
    coarse = tuple(int(x) for x in a.coarse.split(","))
    rows = compare(a.pop, a.gens, a.backend, coarse)
    print(f"backend {a.backend}: hypervolume normalised to the study grid's front (reference 1.1 per axis)")
    print(f"{'method':<24} {'evaluations':>11} {'front':>6} {'hypervolume':>12} {'wall_s':>8}")
    for m, n, k, hv, wall in rows:
        print(f"{m:<24} {n:>11} {k:>6} {hv:>12.4f} {wall:>8.1f}")


if __name__ == "__main__":
    main()

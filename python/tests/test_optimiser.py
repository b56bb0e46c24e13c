"""The NSGA-II example at a small size: each generation is one batch of hevsweep.run, its front
is feasible, and the hypervolume is measured as documented."""

import importlib.util

import numpy as np
import pytest


@pytest.fixture(scope="module")
def example(repo):
    spec = importlib.util.spec_from_file_location("nsga2_pack_sizing", repo / "examples" / "nsga2_pack_sizing.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_hypervolume_by_hand(example):
    ideal, nadir = np.zeros(3), np.ones(3)
    # One point at the ideal dominates the whole box up to the reference 1.1: 1.1^3.
    assert example.hypervolume(np.zeros((1, 3)), ideal, nadir) == pytest.approx(1.331)
    # At the nadir: the margin's cube, 0.1^3.
    assert example.hypervolume(np.ones((1, 3)), ideal, nadir) == pytest.approx(0.001)
    assert example.hypervolume(np.empty((0, 3)), ideal, nadir) == 0.0


def test_nsga2_hands_each_generation_to_one_batch(example):
    F, problem, _ = example.nsga2(pop=8, gens=2, backend="cpu")
    assert len(problem.batches) == 2 and all(1 <= b <= 8 for b in problem.batches)
    first = problem.rows[0]
    # The variants ran as given: whole cells, in the box.
    assert first["battery.n_series"].dtype.is_integer()
    assert first["battery.n_series"].is_between(96, 136).all()
    assert first["n_series"].to_list() == first["battery.n_series"].to_list()
    # Every point of the returned front meets the study's limits and ran the WLTP procedure.
    rows = __import__("polars").concat(problem.rows)
    G = example.constraints_of(rows)
    F_all = example.objectives_of(rows)
    feasible = F_all[(G <= 0).all(axis=1)]
    for f in F:
        assert any(np.array_equal(f, g) for g in feasible)
    assert (rows["eaer_km"] > 0).all()

"""DE and CoDE: reference problems, seed repeatability, budget accounting, bounds, callback, errors."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr_planner.planning.code import CoDESolver, solve_code
from tdcr_planner.planning.de import DESolver, rand1bin, solve_de, trials

SHIFT = np.array([0.5, -1.0, 2.0, 0.25, -0.75])
BOUNDS = np.tile([-5.0, 5.0], (5, 1))
GROUPS = ([0, 2, 4], [1, 3])


class Counting:
    """A vectorised shifted sphere that records how it was called."""

    def __init__(self):
        self.calls, self.rows = 0, 0

    def __call__(self, X):
        X = np.asarray(X)
        assert X.ndim == 2 and X.shape[1] == 5
        self.calls += 1
        self.rows += len(X)
        return np.sum((X - SHIFT) ** 2, axis=1)


def test_de_finds_the_sphere_optimum_and_counts_its_budget():
    f = Counting()
    res = solve_de(f, BOUNDS, popsize=20, mutation=0.5, recombination=0.9, maxiter=200, rng=1)
    assert res.fun < 1e-6
    np.testing.assert_allclose(res.x, SHIFT, atol=1e-3)
    assert res.success and res.message == "Maximum number of iterations (200) has been reached."
    assert res.nit == 200 and res.nfev == 20 * 201 == f.rows
    assert f.calls == 201  # the whole population in one call per generation
    assert res.population.shape == (20, 5) and res.population_energies.shape == (20,)
    assert len(res.history) == 201 and np.all(np.diff(res.history) <= 0)
    assert res.history[-1] == res.fun
    assert set(res.timings) == {"total_s", "evaluation_s"}
    assert 0 < res.timings["evaluation_s"] <= res.timings["total_s"]


def test_code_finds_the_sphere_optimum_with_one_batch_per_generation():
    f = Counting()
    res = solve_code(f, BOUNDS, GROUPS, popsize=12, mutation=0.5, recombination=0.9, maxiter=150, rng=2)
    assert res.fun < 1e-4
    np.testing.assert_allclose(res.x, SHIFT, atol=1e-2)
    assert f.calls == 151
    # Both sub-populations every generation, plus the representative combination when T changed.
    assert 2 * 12 * 151 <= res.nfev <= 2 * 12 * 151 + 150 and res.nfev == f.rows
    assert res.population.shape == (24, 5)
    assert np.all(np.diff(res.history) <= 0)


@pytest.mark.parametrize("solver", ["de", "code"])
def test_same_seed_same_result(solver):
    def run(seed):
        if solver == "de":
            return solve_de(Counting(), BOUNDS, popsize=10, maxiter=20, rng=seed)
        return solve_code(Counting(), BOUNDS, GROUPS, popsize=8, maxiter=20, rng=seed)

    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.history, b.history)
    np.testing.assert_array_equal(a.population, b.population)
    assert not np.array_equal(a.x, c.x)
    d = run(np.random.default_rng(5))  # a Generator seeded alike gives the same run
    np.testing.assert_array_equal(a.x, d.x)


def test_representatives_are_the_elites_of_their_sub_populations():
    s = CoDESolver(Counting(), BOUNDS, GROUPS, popsize=8, maxiter=5, rng=0)
    for _ in s:
        for k, g in enumerate(s.groups):
            best = s.subpops[k][np.argmin(s.energies[k])]
            np.testing.assert_array_equal(s.context[g], best)
    assert s.best_f <= min(e.min() for e in s.energies)


def test_rand1bin_mutant_and_crossover():
    rng = np.random.default_rng(0)
    pop = rng.normal(size=(10, 4))
    trial = rand1bin(pop, 1.0, 0.0, rng)  # CR = 0: exactly one coordinate from the mutant
    assert np.all(np.sum(trial != pop, axis=1) <= 1)
    full = rand1bin(pop, 1.0, 1.0, np.random.default_rng(3))
    assert np.all(np.sum(full != pop, axis=1) == 4)
    # Every mutant is x_r1 + F (x_r2 - x_r3) of three members other than the target.
    for i, v in enumerate(full):
        others = [j for j in range(10) if j != i]
        hits = [(a, b, c) for a in others for b in others for c in others if len({a, b, c}) == 3
                and np.allclose(v, pop[a] + pop[b] - pop[c])]
        assert hits
    with pytest.raises(ValueError, match="rand1bin needs a population of at least 4, got 3"):
        rand1bin(pop[:3], 1.0, 0.5, rng)


def test_bounds_are_hard_and_periodic_coordinates_wrap():
    bounds = np.array([[0.0, 1.0], [-np.pi, np.pi]])
    s = DESolver(lambda X: np.sum(X**2, axis=1), bounds, popsize=6, maxiter=0,
                 periodic=[False, True], rng=0)
    x = np.array([[-0.25, np.pi + 0.5], [1.5, -np.pi - 0.5], [3.0, 0.1]])
    np.testing.assert_allclose(s.project(x), [[0.25, -np.pi + 0.5], [0.5, np.pi - 0.5], [0.0, 0.1]])
    res = solve_de(lambda X: -np.sum(X, axis=1), BOUNDS, popsize=8, maxiter=30, mutation=2.0, rng=0)
    assert np.all(res.population >= -5) and np.all(res.population <= 5)


def test_callback_stops_the_run():
    seen = []

    def stop_at_3(intermediate):
        seen.append(intermediate.nit)
        return intermediate.nit >= 3

    res = solve_code(Counting(), BOUNDS, GROUPS, popsize=6, maxiter=50, rng=0, callback=stop_at_3)
    assert seen == [1, 2, 3] and res.nit == 3 and not res.success
    assert res.message == "callback function requested stop early"

    def raise_stop(intermediate):
        raise StopIteration

    res = solve_de(Counting(), BOUNDS, popsize=6, maxiter=50, rng=0, callback=raise_stop)
    assert res.nit == 1 and not res.success and len(res.history) == 2


def test_nan_costs_never_win():
    res = solve_de(lambda X: np.where(X[:, 0] > 0, np.nan, np.sum(X**2, axis=1)), BOUNDS, popsize=10,
                   maxiter=20, rng=0)
    assert np.isfinite(res.fun) and res.x[0] <= 0


@pytest.mark.parametrize("kwargs, message", [
    ({"bounds": [[0, 1, 2]]}, r"bounds must have shape \(D, 2\), got \(1, 3\)"),
    ({"bounds": [[1.0, 0.0]]}, "bounds must be finite with lower <= upper in every row"),
    ({"popsize": 3}, "popsize must be >= 4, got 3"),
    ({"recombination": 1.5}, r"recombination must be in \[0, 1\], got 1.5"),
    ({"mutation": 0.0}, r"mutation must be > 0 or a \(low, high\) dithering range, got 0.0"),
    ({"mutation": (1.0, 0.5)}, r"mutation must be > 0 or a \(low, high\) dithering range, got \(1.0, 0.5\)"),
    ({"strategy": "best2exp"}, r"unknown strategy 'best2exp' \(valid: rand1bin, best1bin\)"),
    ({"maxiter": -1}, "maxiter must be >= 0, got -1"),
    ({"periodic": [True]}, r"periodic must have 5 entries, got shape \(1,\)"),
])
def test_de_refuses_bad_settings(kwargs, message):
    args = {"bounds": BOUNDS, **kwargs}
    with pytest.raises(ValueError, match=message):
        solve_de(Counting(), **args)


@pytest.mark.parametrize("groups", [([0, 1, 2], [3]), ([0, 1, 2, 3, 4],), ([0, 1, 2], [2, 3, 4]),
                                    ([0, 1, 2, 3, 4], [])])
def test_code_refuses_groups_that_do_not_partition(groups):
    with pytest.raises(ValueError, match="groups must split range"):
        solve_code(Counting(), BOUNDS, groups)


def test_best1bin_and_dithering():
    rng = np.random.default_rng(0)
    pop = rng.normal(size=(8, 3))
    energies = np.arange(8.0)[::-1]  # member 7 is the best
    v = trials(pop, energies, "best1bin", 0.5, 1.0, np.random.default_rng(1))
    for row in v:  # x_best + F (x_r1 - x_r2)
        pairs = [(a, b) for a in range(8) for b in range(8) if a != b]
        assert any(np.allclose(row, pop[7] + 0.5 * (pop[a] - pop[b])) for a, b in pairs)
    s = DESolver(Counting(), BOUNDS, popsize=6, maxiter=0, mutation=(0.5, 1.0), rng=0)
    F = [s.scale_factor() for _ in range(200)]
    assert 0.5 <= min(F) < 0.55 and 0.95 < max(F) <= 1.0
    res = solve_code(Counting(), BOUNDS, GROUPS, popsize=10, mutation=(0.5, 1.0), recombination=0.7,
                     maxiter=60, rng=0, strategy="best1bin")
    assert res.fun < 1e-6


def _rastrigin(X):
    X = np.atleast_2d(X) - SHIFT
    return 10 * X.shape[1] + np.sum(X**2 - 10 * np.cos(2 * np.pi * X), axis=1)


def test_de_rand1bin_converges_like_scipys_with_the_same_settings():
    """scipy's differential_evolution as the reference for our DE/rand/1/bin on a multimodal cost.

    Same operators (rand1bin, F = 0.7, CR = 0.9), population 20, 100 generations, uniform random
    starts; over 8 seeds each, the median best costs agree within a factor of 2.
    """
    from scipy.optimize import differential_evolution

    ours, ref = [], []
    for seed in range(8):
        ours.append(solve_de(_rastrigin, BOUNDS, popsize=20, mutation=0.7, recombination=0.9, maxiter=100,
                             rng=seed).fun)
        rng = np.random.default_rng(100 + seed)
        init = rng.uniform(-5, 5, (20, 5))
        ref.append(differential_evolution(lambda x: _rastrigin(x.T), BOUNDS, strategy="rand1bin",
                                          mutation=0.7, recombination=0.9, init=init, maxiter=100, tol=0,
                                          polish=False, vectorized=True, updating="deferred", rng=rng).fun)
    ratio = np.median(ours) / np.median(ref)
    assert 0.5 < ratio < 2.0, (ours, ref)

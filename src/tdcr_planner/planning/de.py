"""Differential evolution, DE/rand/1/bin with greedy selection (paper eq. 22-25).

(DE/best/1/bin and dithered F, scipy's defaults, are available for comparison.)

Shaped like scipy's ``differential_evolution``: a thin :func:`solve_de` over
:class:`DESolver`, one generation per ``next(solver)``, the whole population
evaluated as one vectorised call ``func(X (n, D)) -> (n,)``, an
``EvolutionResult`` with scipy's field names, and ``callback(intermediate_result)``
that stops the run by returning True or raising StopIteration.

Bounds are hard: a mutant coordinate outside its interval is reflected back
into it (clipped if it overshoots the other side); coordinates flagged
``periodic`` (the azimuths phi) wrap around instead.
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError

__all__ = ["EvolutionResult", "EvolutionSolver", "DESolver", "solve_de", "rand1bin", "trials", "STRATEGIES"]

#: Mutation strategies: the paper's DE/rand/1/bin and scipy's default DE/best/1/bin.
STRATEGIES = ("rand1bin", "best1bin")


@dataclass
class EvolutionResult:
    """Result of :func:`solve_de` or :func:`~tdcr_planner.planning.code.solve_code`.

    Attributes
    ----------
    x : ndarray (D,)
        Best decision vector found.
    fun : float
        Its cost.
    nit : int
        Generations run.
    nfev : int
        Cost evaluations (rows passed to ``func``).
    success : bool
        True when the generation budget was used up normally.
    message : str
    population : ndarray (n, D)
        Final population (CoDE: the sub-populations combined with the representatives).
    population_energies : ndarray (n,)
    history : ndarray (nit + 1,)
        Best cost so far after initialisation and after every generation.
    timings : dict
        ``total_s`` wall time and ``evaluation_s`` spent inside ``func``, s.
    """

    x: np.ndarray
    fun: float
    nit: int
    nfev: int
    success: bool
    message: str
    population: np.ndarray
    population_energies: np.ndarray
    history: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)


def rand1bin(pop: np.ndarray, mutation: float, recombination: float, rng: np.random.Generator) -> np.ndarray:
    """Trial vectors of DE/rand/1/bin (eq. 23-24) for a population (n, D), n >= 4.

    ``v_i = x_r1 + F (x_r2 - x_r3)`` with r1, r2, r3 distinct and different
    from i; binomial crossover with probability CR and one forced coordinate.
    """
    return trials(pop, None, "rand1bin", mutation, recombination, rng)


def trials(pop: np.ndarray, energies: np.ndarray | None, strategy: str, mutation: float, recombination: float,
           rng: np.random.Generator) -> np.ndarray:
    """Trial vectors of ``strategy`` for a population (n, D), n >= 4.

    ``"rand1bin"`` (the paper's eq. 23): ``v_i = x_r1 + F (x_r2 - x_r3)``;
    ``"best1bin"`` (scipy's default): ``v_i = x_best + F (x_r1 - x_r2)``, with
    x_best the member of lowest ``energies``. The r's are distinct and differ
    from i; binomial crossover (eq. 24) with probability CR and one forced
    coordinate.
    """
    n, d = pop.shape
    if n < 4:
        raise InputError(f"{strategy} needs a population of at least 4, got {n}")
    keys = rng.random((n, n))
    keys[np.arange(n), np.arange(n)] = np.inf  # never pick the target itself
    r = np.argsort(keys, axis=1)[:, :3]
    if strategy == "rand1bin":
        mutant = pop[r[:, 0]] + mutation * (pop[r[:, 1]] - pop[r[:, 2]])
    elif strategy == "best1bin":
        if energies is None:
            raise InputError("best1bin needs the population's energies")
        mutant = pop[int(np.argmin(energies))] + mutation * (pop[r[:, 0]] - pop[r[:, 1]])
    else:
        raise InputError(f"unknown strategy {strategy!r} (valid: {', '.join(STRATEGIES)})")
    cross = rng.random((n, d)) < recombination
    cross[np.arange(n), rng.integers(0, d, n)] = True
    return np.where(cross, mutant, pop)


class EvolutionSolver(abc.ABC):
    """Machinery shared by DE and CoDE: bounds, rng, budget, history, callback, result.

    Subclasses implement ``_initialise()`` and ``_generation()``, both of
    which evaluate through :meth:`_evaluate` and keep ``best_x``/``best_f``,
    and ``_population()``.
    """

    def __init__(self, func: Callable[[np.ndarray], np.ndarray], bounds: ArrayLike, *,
                 mutation: float | tuple[float, float] = 1.0, recombination: float = 0.8, maxiter: int = 150,
                 periodic: ArrayLike | None = None, rng: int | np.random.Generator | None = None,
                 callback: Callable[[EvolutionResult], bool | None] | None = None, strategy: str = "rand1bin",
                 x0: ArrayLike | None = None) -> None:
        b = np.asarray(bounds, dtype=float)
        if b.ndim != 2 or b.shape[1] != 2 or len(b) == 0:
            raise InputError(f"bounds must have shape (D, 2), got {b.shape}")
        if not np.all(np.isfinite(b)) or np.any(b[:, 1] < b[:, 0]):
            raise InputError("bounds must be finite with lower <= upper in every row")
        if not 0.0 <= recombination <= 1.0:
            raise InputError(f"recombination must be in [0, 1], got {recombination}")
        m = np.atleast_1d(np.asarray(mutation, dtype=float))
        if m.size not in (1, 2) or not np.all(m > 0.0) or (m.size == 2 and m[1] < m[0]):
            raise InputError(f"mutation must be > 0 or a (low, high) dithering range, got {mutation}")
        if strategy not in STRATEGIES:
            raise InputError(f"unknown strategy {strategy!r} (valid: {', '.join(STRATEGIES)})")
        if maxiter < 0:
            raise InputError(f"maxiter must be >= 0, got {maxiter}")
        self.func, self.lower, self.upper = func, b[:, 0].copy(), b[:, 1].copy()
        self.periodic = np.zeros(len(b), bool) if periodic is None else np.asarray(periodic, bool)
        if self.periodic.shape != (len(b),):
            raise InputError(f"periodic must have {len(b)} entries, got shape {self.periodic.shape}")
        self._mutation = m
        self.strategy, self.recombination, self.maxiter = strategy, float(recombination), int(maxiter)
        self.rng = np.random.default_rng(rng)
        x0 = np.zeros((0, len(b))) if x0 is None else np.atleast_2d(np.asarray(x0, dtype=float))
        if x0.ndim != 2 or x0.shape[1] != len(b) or not np.all(np.isfinite(x0)):
            raise InputError(f"x0 must be finite vectors of {len(b)} entries, got shape {x0.shape}")
        #: Warm-start vectors (n0, D), brought into the bounds; they replace the first random members.
        self.x0 = self.project(x0) if len(x0) else x0
        self.callback = callback
        self.nit = self.nfev = 0
        self.best_x, self.best_f = np.full(len(b), np.nan), np.inf
        self.history: list[float] = []
        self._eval_s = 0.0
        self._t0 = time.perf_counter()
        self._initialise()
        self.history.append(self.best_f)

    @property
    def dim(self) -> int:
        """D, the number of decision variables."""
        return len(self.lower)

    def random_vectors(self, n: int, cols: np.ndarray | None = None) -> np.ndarray:
        """n uniform random vectors in the bounds (eq. 22), restricted to ``cols`` if given."""
        lo, hi = (self.lower, self.upper) if cols is None else (self.lower[cols], self.upper[cols])
        return lo + self.rng.random((n, len(lo))) * (hi - lo)

    def scale_factor(self) -> float:
        """F of this generation: fixed, or drawn uniformly from the dithering range (as scipy does)."""
        m = self._mutation
        return float(m[0]) if m.size == 1 else float(self.rng.uniform(m[0], m[1]))

    def _trials(self, pop: np.ndarray, energies: np.ndarray, F: float) -> np.ndarray:
        return trials(pop, energies, self.strategy, F, self.recombination, self.rng)

    def project(self, x: np.ndarray, cols: np.ndarray | None = None) -> np.ndarray:
        """Bring vectors (..., k) into the bounds of ``cols``: reflect, or wrap periodic ones."""
        sl = slice(None) if cols is None else cols
        lo, hi, per = self.lower[sl], self.upper[sl], self.periodic[sl]
        width = hi - lo
        wrapped = lo + np.mod(x - lo, np.where(width > 0, width, 1.0))
        reflected = np.where(x < lo, 2 * lo - x, np.where(x > hi, 2 * hi - x, x))
        return np.clip(np.where(per, wrapped, reflected), lo, hi)

    def _evaluate(self, X: np.ndarray) -> np.ndarray:
        t = time.perf_counter()
        f = np.asarray(self.func(X), dtype=float).reshape(len(X))
        self._eval_s += time.perf_counter() - t
        self.nfev += len(X)
        f = np.where(np.isnan(f), np.inf, f)  # a NaN cost never wins a selection
        k = int(np.argmin(f))
        if f[k] < self.best_f:
            self.best_f, self.best_x = float(f[k]), X[k].copy()
        return f

    @abc.abstractmethod
    def _initialise(self) -> None:
        """Make and evaluate the first population."""

    @abc.abstractmethod
    def _generation(self) -> None:
        """Evolve the population by one generation."""

    @abc.abstractmethod
    def _population(self) -> tuple[np.ndarray, np.ndarray]:
        """The current population (n, D) and its costs (n,)."""

    def __iter__(self) -> Self:
        return self

    def __next__(self) -> tuple[np.ndarray, float]:
        """Run one generation; returns the best (x, fun) so far. StopIteration at maxiter."""
        if self.nit >= self.maxiter:
            raise StopIteration
        self._generation()
        self.nit += 1
        self.history.append(self.best_f)
        return self.best_x, self.best_f

    def result(self, success: bool = True, message: str = "") -> EvolutionResult:
        """The current state as a result object."""
        pop, energies = self._population()
        return EvolutionResult(
            x=self.best_x.copy(), fun=self.best_f, nit=self.nit, nfev=self.nfev, success=success,
            message=message or f"Maximum number of iterations ({self.maxiter}) has been reached.",
            population=pop, population_energies=energies, history=np.array(self.history),
            timings={"total_s": time.perf_counter() - self._t0, "evaluation_s": self._eval_s},
        )

    def solve(self) -> EvolutionResult:
        """Run every generation (or until the callback stops the run)."""
        for _ in self:
            if self.callback is not None:
                try:
                    stop = bool(self.callback(self.result(message="in progress")))
                except StopIteration:
                    stop = True
                if stop:
                    return self.result(False, "callback function requested stop early")
        return self.result()


class DESolver(EvolutionSolver):
    """DE/rand/1/bin over one population of ``popsize`` vectors (paper baseline: 2 N_p = 40)."""

    def __init__(self, func: Callable[[np.ndarray], np.ndarray], bounds: ArrayLike, *, popsize: int = 40,
                 **options: Any) -> None:
        if popsize < 4:
            raise InputError(f"popsize must be >= 4, got {popsize}")
        self.popsize = int(popsize)
        super().__init__(func, bounds, **options)

    def _initialise(self) -> None:
        self.pop = self.random_vectors(self.popsize)
        n0 = min(len(self.x0), self.popsize)
        self.pop[:n0] = self.x0[:n0]
        self.energies = self._evaluate(self.pop)

    def _generation(self) -> None:
        trial = self.project(self._trials(self.pop, self.energies, self.scale_factor()))
        f = self._evaluate(trial)
        better = f <= self.energies  # eq. (25): ties go to the trial
        self.pop[better], self.energies[better] = trial[better], f[better]

    def _population(self) -> tuple[np.ndarray, np.ndarray]:
        return self.pop.copy(), self.energies.copy()


def solve_de(func: Callable[[np.ndarray], np.ndarray], bounds: ArrayLike, *, popsize: int = 40,
             mutation: float | tuple[float, float] = 1.0, recombination: float = 0.8, maxiter: int = 150,
             periodic: ArrayLike | None = None, rng: int | np.random.Generator | None = None,
             callback: Callable[[EvolutionResult], bool | None] | None = None, strategy: str = "rand1bin",
             x0: ArrayLike | None = None) -> EvolutionResult:
    """Minimise a vectorised ``func(X (n, D)) -> (n,)`` over a box by DE/rand/1/bin.

    Parameters
    ----------
    func : callable
        Batched cost; called once per generation with the whole population.
    bounds : array_like, shape (D, 2)
    popsize : int
        Population size (the paper's DE baseline uses 2 N_p = 40).
    mutation : float or (float, float)
        F (Table 1: 1), or a range it is drawn from every generation (dithering).
    recombination : float
        CR (Table 1: 0.8).
    maxiter : int
        Generations (Table 1: 150).
    periodic : array_like of bool (D,), optional
        Coordinates that wrap around instead of reflecting at the bounds.
    rng : None, int or numpy.random.Generator
    callback : callable, optional
        ``callback(intermediate_result) -> bool``; True (or StopIteration) stops.
    strategy : {"rand1bin", "best1bin"}
        Mutation (the paper's DE/rand/1/bin by default).
    x0 : array_like, shape (D,) or (n0, D), optional
        Warm-start vectors: they take the place of the first n0 random
        members of the initial population (the random draws stay the same,
        so without x0 nothing changes).

    Returns
    -------
    EvolutionResult
    """
    return DESolver(func, bounds, popsize=popsize, mutation=mutation, recombination=recombination,
                    maxiter=maxiter, periodic=periodic, rng=rng, callback=callback, strategy=strategy,
                    x0=x0).solve()

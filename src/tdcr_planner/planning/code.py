"""CoDE: co-evolutionary DE with one sub-population per robot segment (paper Section 3.3.2).

The decision vector is split into groups of coordinates (for the planner:
segment 1's ``(theta1, phi1, z_T)`` genes of every key frame, and segment
2's ``(theta2, phi2)``). Each group evolves as its own sub-population of
``popsize`` vectors by DE/rand/1/bin (or ``strategy="best1bin"``, each
sub-population's own best as the base vector). A representative pool T holds one
member per sub-population, initially a random one. A member or trial of
sub-population k is evaluated *combined* with the representatives of the
other groups. After every generation the best member of each
sub-population (lowest combined cost) becomes its representative (elite
replacement).

The sub-populations evolve in parallel: every generation the trials of all
sub-populations, plus the representative combination itself when T changed,
are evaluated as **one** batch call of ``func``. Selection compares a trial
with its target's cost, which was computed with the representatives of its
own generation (the usual cooperative-coevolution approximation). The
returned ``x`` is the best combined vector ever evaluated.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from .de import EvolutionResult, EvolutionSolver

__all__ = ["CoDESolver", "solve_code"]


class CoDESolver(EvolutionSolver):
    """Co-evolutionary DE over disjoint coordinate groups (see the module docstring).

    Parameters
    ----------
    func : callable
        Batched cost ``func(X (n, D)) -> (n,)``.
    bounds : array_like (D, 2)
    groups : sequence of index arrays
        A partition of ``range(D)``, one sub-population per group.
    popsize : int
        Members per sub-population (Table 1: N_p = 20).
    **options
        ``mutation``, ``recombination``, ``maxiter``, ``periodic``, ``rng``,
        ``callback``, ``strategy`` as for :class:`~tdcr_planner.planning.de.DESolver`.
    """

    def __init__(self, func: Callable[[np.ndarray], np.ndarray], bounds: ArrayLike,
                 groups: Sequence[ArrayLike], *, popsize: int = 20, **options: Any) -> None:
        d = np.asarray(bounds).shape[0] if np.ndim(bounds) == 2 else -1
        self.groups = [np.asarray(g, dtype=int).ravel() for g in groups]
        flat = np.sort(np.concatenate(self.groups)) if self.groups else np.zeros(0, int)
        if len(self.groups) < 2 or any(len(g) == 0 for g in self.groups) or \
                not np.array_equal(flat, np.arange(d)):
            raise InputError("groups must split range(D) into at least 2 non-empty disjoint index sets")
        if popsize < 4:
            raise InputError(f"popsize must be >= 4, got {popsize}")
        self.popsize = int(popsize)
        super().__init__(func, bounds, **options)

    def _combine(self, k: int, members: np.ndarray) -> np.ndarray:
        """Full vectors: the representatives with group k replaced by ``members`` (n, |G_k|)."""
        X = np.tile(self.context, (len(members), 1))
        X[:, self.groups[k]] = members
        return X

    def _evaluate_groups(self, parts: list[np.ndarray], with_context: bool) -> list[np.ndarray]:
        """Costs of every group's candidates combined with T, in one batch call."""
        blocks = [self._combine(k, p) for k, p in enumerate(parts)]
        if with_context:
            blocks.append(self.context[None])
        f = self._evaluate(np.concatenate(blocks))
        if with_context:
            self.context_f = float(f[-1])
        return np.split(f[:sum(len(p) for p in parts)], np.cumsum([len(p) for p in parts])[:-1])

    def _initialise(self) -> None:
        self.subpops = [self.random_vectors(self.popsize, g) for g in self.groups]
        pick = [int(self.rng.integers(self.popsize)) for _ in self.groups]
        n0 = min(len(self.x0), self.popsize)
        if n0:  # warm starts: their parts replace the first members, the first one is T
            for k, g in enumerate(self.groups):
                self.subpops[k][:n0] = self.x0[:n0][:, g]
            pick = [0] * len(self.groups)
        self.context = np.empty(self.dim)  # the representative pool T, as one full vector
        for k, g in enumerate(self.groups):
            self.context[g] = self.subpops[k][pick[k]]
        self.context_f = np.inf
        self.energies = self._evaluate_groups(self.subpops, with_context=False)
        self._replace_elites()

    def _replace_elites(self) -> None:
        """Each sub-population's best member becomes its representative in T."""
        changed = False
        for k, g in enumerate(self.groups):
            best = self.subpops[k][int(np.argmin(self.energies[k]))]
            if not np.array_equal(self.context[g], best):
                self.context[g], changed = best, True
        self._context_stale = changed

    def _generation(self) -> None:
        F = self.scale_factor()
        trials = [self.project(self._trials(p, e, F), g)
                  for p, e, g in zip(self.subpops, self.energies, self.groups, strict=True)]
        f = self._evaluate_groups(trials, with_context=self._context_stale)
        for k in range(len(self.groups)):
            better = f[k] <= self.energies[k]
            self.subpops[k][better], self.energies[k][better] = trials[k][better], f[k][better]
        self._replace_elites()

    def _population(self) -> tuple[np.ndarray, np.ndarray]:
        X = np.concatenate([self._combine(k, p) for k, p in enumerate(self.subpops)])
        return X, np.concatenate(self.energies)


def solve_code(func: Callable[[np.ndarray], np.ndarray], bounds: ArrayLike, groups: Sequence[ArrayLike], *,
               popsize: int = 20, mutation: float | tuple[float, float] = 1.0, recombination: float = 0.8,
               maxiter: int = 150, periodic: ArrayLike | None = None,
               rng: int | np.random.Generator | None = None,
               callback: Callable[[EvolutionResult], bool | None] | None = None, strategy: str = "rand1bin",
               x0: ArrayLike | None = None) -> EvolutionResult:
    """Minimise a vectorised ``func(X (n, D)) -> (n,)`` by co-evolutionary DE.

    Parameters
    ----------
    func : callable
        Batched cost; called once per generation.
    bounds : array_like, shape (D, 2)
    groups : sequence of index arrays
        Partition of the coordinates into sub-populations.
    popsize : int
        Members per sub-population (Table 1: N_p = 20).
    mutation : float or (float, float)
        F (Table 1: 1), or a dithering range drawn from every generation.
    recombination : float
        CR (Table 1: 0.8).
    maxiter : int
        Generations (Table 1: 150).
    periodic : array_like of bool (D,), optional
    rng : None, int or numpy.random.Generator
    callback : callable, optional
        ``callback(intermediate_result) -> bool``; True (or StopIteration) stops.
    strategy : {"rand1bin", "best1bin"}
        Mutation inside each sub-population (the paper's DE/rand/1/bin by default).
    x0 : array_like, shape (D,) or (n0, D), optional
        Warm-start vectors: each group's part replaces the first n0 members of
        its sub-population, and the first vector is the initial
        representative pool T.

    Returns
    -------
    EvolutionResult
        ``population`` holds every sub-population's members combined with T.
    """
    return CoDESolver(func, bounds, groups, popsize=popsize, mutation=mutation,
                      recombination=recombination, maxiter=maxiter, periodic=periodic, rng=rng,
                      callback=callback, strategy=strategy, x0=x0).solve()

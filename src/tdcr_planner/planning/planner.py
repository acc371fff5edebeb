"""``plan(robot, scene, method=...)``: one entry point over every planning method.

``METHODS`` (a :class:`~tdcr_planner.registry.Registry`) maps a method name to
its function (the OMPL-based baselines are imported only when used, so they
cost nothing until asked for). Every function has the signature
``func(robot, scene, rng=None, progress=None, **options) -> Plan``;
``progress(fraction, text)`` reports progress and may be None. Register
another method with ``METHODS.add(name, func)``.

The evolutionary methods (``"code"``, ``"de"``) plan from the scene's start
(configuration, or least-bending IK of the start tip) to its goal. Two
presets (:data:`PRESETS`) set every option:

* ``"paper"``: the paper exactly, Table 1: CoDE with two sub-populations of
  N_p = 20 (DE: one of 2 N_p = 40), F = 1, CR = 0.8, 150 generations,
  w_eta = 10, w_a = 5, binary penalty P = 50, random initialisation, N = 6
  key frames, M = 31 dense samples; one search. ``reproduce`` uses it.
* ``"default"``: what the success benchmark (``benchmarks/bench_success.py``)
  found to work: N = 4 key frames (then 6, 5 and 8 on restarts), F = 0.5,
  a graded penalty (P plus 20 per mm of each obstacle's deepest violation),
  a smoothness term (2000 mm times the std of the dense tip path's curvature:
  much smoother plans for a little more length),
  a 1 mm search margin above the clearance at the samples, warm starts
  (straight bending-vector motions from the start to the scene's goal IK
  solutions, the cheapest of them seed the initial population), restarts
  until a certified plan is found or the time budget (5 s) runs out, each
  search stopped once its best cost gains under 0.1 % in 40 generations. (No
  final local polish: on this discontinuous cost scipy's local methods made
  plans worse or bought little for seconds; ``benchmarks/README.md``.)

Whatever the preset, the written plan is certified
(:mod:`~tdcr_planner.planning.certify`). With the default preset a chosen
vector whose continuous motion fails the certificate is repaired by
sampling its key-frame splines more densely (M -> 2M - 1 -> 4M - 3, kept
only when certified) and otherwise rejected for the next search; the paper
preset writes the searched M = 31 sequence as it is, so that it stays the
paper's. A plan that fails is written with ``collision_free`` false, never
claimed collision-free.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..io.progress import ProgressOption, reporting
from ..model import kinematics as kin
from ..registry import Registry
from .certify import Certificate, certify
from .code import solve_code
from .cost import CostWeights, PlanningProblem
from .de import EvolutionResult, solve_de
from .endpoints import endpoint_configurations
from .plan import GOAL_TOLERANCE_MM, Plan
from .trajectory import DEFAULT_SAMPLES, Trajectory

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.scene import Scene

__all__ = ["METHODS", "PRESETS", "PlannerSettings", "get_preset", "get_method",
           "plan", "plan_evolutionary", "plan_code", "plan_de", "TABLE1",
           "GOAL_TOLERANCE_MM"]

#: The paper's Table 1 (CoDE; DE uses twice the population).
TABLE1 = {"popsize": 20, "mutation": 1.0, "recombination": 0.8, "maxiter": 150,
          "eta": 10.0, "angle": 5.0, "penalty": 50.0}


@dataclass(frozen=True)
class PlannerSettings:
    """Every option of the evolutionary methods: a preset (:data:`PRESETS`), or one with overrides.

    The keywords of :func:`plan_evolutionary` (and of ``plan(..., method="code")``)
    are these fields' names.

    Attributes
    ----------
    popsize : int or None
        Population per sub-population for CoDE (N_p), whole population for
        DE; None: N_p = 20 for CoDE, 2 N_p = 40 for DE.
    mutation : float or (float, float)
        F, or a dithering range (LO, HI).
    recombination : float
        CR.
    maxiter : int
        Generations per search.
    key_frames : int
        Key frames N of the first search, start and goal included.
    samples : int
        Dense samples M.
    penalty_per : {"obstacle", "configuration"}
    strategy : {"rand1bin", "best1bin"}
    weights : CostWeights
    margin_mm : float
        Search margin above the scene's clearance at the samples, mm.
    warm_starts : int
        How many straight-motion seeds join the initial population.
    time_budget_s : float or None
        Wall time for the searches, s; None: one search, to its end.
    restart_key_frames : tuple of int
        Key-frame counts of the restarts (empty: no restart).
    patience : int or None
        Stop a search whose best cost improved by under 0.1 % in that many
        generations; None: never.
    repair : bool
        Densify a chosen vector whose continuous motion fails the certificate.
    """

    popsize: int | None
    mutation: float | tuple[float, float]
    recombination: float
    maxiter: int
    key_frames: int
    samples: int
    penalty_per: str
    strategy: str
    weights: CostWeights
    margin_mm: float
    warm_starts: int
    time_budget_s: float | None
    restart_key_frames: tuple[int, ...]
    patience: int | None
    repair: bool

    @classmethod
    def options(cls) -> tuple[str, ...]:
        """The names of the options, in the order plan files record them."""
        return tuple(f.name for f in fields(cls))

    def with_options(self, options: Mapping[str, object], method: str) -> PlannerSettings:
        """These settings with ``options`` replaced (a None value keeps the setting).

        InputError naming the first unknown option (of ``method``) and listing the valid ones.
        """
        unknown = sorted(set(options) - set(self.options()))
        if unknown:
            valid = ", ".join(sorted({*self.options(), "preset", "callback", "anytime"}))
            raise InputError(f"unknown option {unknown[0]!r} of {method} (valid: {valid})")
        changes: dict[str, Any] = {k: v for k, v in options.items() if v is not None}  # replace's keywords
        return replace(self, **changes)


#: Every option of the evolutionary methods, per preset (read-only).
PRESETS: Mapping[str, PlannerSettings] = MappingProxyType({
    "paper": PlannerSettings(
        popsize=None, mutation=TABLE1["mutation"], recombination=TABLE1["recombination"],
        maxiter=int(TABLE1["maxiter"]), key_frames=6, samples=DEFAULT_SAMPLES, penalty_per="obstacle",
        strategy="rand1bin", weights=CostWeights(TABLE1["eta"], TABLE1["angle"], TABLE1["penalty"]),
        margin_mm=0.0, warm_starts=0, time_budget_s=None, restart_key_frames=(), patience=None, repair=False),
    "default": PlannerSettings(
        popsize=None, mutation=0.5, recombination=TABLE1["recombination"], maxiter=int(TABLE1["maxiter"]),
        key_frames=4, samples=DEFAULT_SAMPLES, penalty_per="obstacle", strategy="rand1bin",
        weights=CostWeights(TABLE1["eta"], TABLE1["angle"], TABLE1["penalty"], depth=20.0, curvature=2000.0),
        margin_mm=1.0, warm_starts=8, time_budget_s=5.0, restart_key_frames=(6, 5, 8), patience=40,
        repair=True),
})


def get_preset(name: str) -> PlannerSettings:
    """The settings of preset ``name``; InputError listing the valid names otherwise."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r} (valid: {', '.join(PRESETS)})")
    return PRESETS[name]


def get_method(name: str) -> Callable[..., Plan]:
    """The planning function registered as ``name``; InputError listing the valid names otherwise."""
    return METHODS[name]


def plan(robot: Robot, scene: Scene, method: str = "code", *, rng: int | np.random.Generator | None = None,
         progress: ProgressOption = True, **options: Any) -> Plan:
    """Plan a motion of ``robot`` through ``scene`` from its start to its goal.

    Parameters
    ----------
    robot : Robot
    scene : Scene
        With start (or start configuration) and goal. A scene whose obstacles move
        (:attr:`Scene.moving`) is planned for where they are at t = 0 (:meth:`Scene.at`); the plan
        keeps the whole scene, motion included, so that a run can move its obstacles.
    method : str
        A key of :data:`METHODS`.
    rng : None, int or numpy.random.Generator
        An int is stored in the plan as its seed.
    progress : bool or callable
        True: a progress bar in a terminal or a notebook (none in a log or a pipe); False:
        none; a callable: ``progress(fraction, text)`` instead (:mod:`tdcr_planner.io.progress`).
    **options
        Passed to the method (for ``"code"``/``"de"`` see :func:`plan_evolutionary`,
        e.g. ``preset="paper"``).

    Returns
    -------
    Plan
        Certified: ``plan.metrics["collision_free"]`` holds for the whole
        continuous motion (``plan.certificate`` says how it was judged).

    Examples
    --------
    >>> import tdcr_planner as tp
    >>> robot, scene = tp.load_robot(), tp.load_scene("case3")
    >>> p = tp.plan(robot, scene, rng=0, time_budget_s=1.0)   # a short search
    >>> p.ok, p.configurations.shape[1], p.metrics.min_clearance_mm >= scene.clearance
    (True, 5, True)
    """
    func = get_method(method)
    with reporting(progress, f"plan {method}") as report:
        if not scene.moving.any():
            return func(robot, scene, rng=rng, progress=report, **options)
        made = func(robot, scene.at(0.0), rng=rng, progress=report, **options)
        return replace(made, scene=scene)


@dataclass
class _Candidate:
    """One search's chosen vector, its dense trajectory and certificate."""

    problem: PlanningProblem
    x: np.ndarray
    trajectory: Trajectory
    certificate: Certificate
    fitness: float
    selected: str
    result: EvolutionResult
    repair: dict[str, Any]

    @property
    def goal_error(self) -> float:
        return float(np.linalg.norm(self.trajectory.tip_path[-1] - self.problem.goal))

    @property
    def ok(self) -> bool:
        return self.certificate.collision_free and self.goal_error <= GOAL_TOLERANCE_MM

    @property
    def rank(self) -> tuple[Any, ...]:
        """Sort key: certified plans first (by cost); then within the limits, on the goal, and clearest."""
        if self.ok:
            return (0, self.fitness)
        c = self.certificate
        return (1, not c.within_limits, self.goal_error > GOAL_TOLERANCE_MM, -min(c.min_clearance_mm, 1e9),
                self.fitness)


def _certified(problem: PlanningProblem, x: np.ndarray, repair: bool) -> tuple[Trajectory, Certificate,
                                                                            dict[str, Any]]:
    """The trajectory of x and its certificate; with ``repair`` densified (M -> 2M - 1 -> 4M - 3) if it fails.

    A denser sampling of the same key-frame splines follows them more
    closely between the samples, where the certificate found the motion too
    close (the straight actuation motion cuts the splines' corners). A
    denser sequence replaces the original only when it is certified.
    """
    samples = problem.samples
    trajectory = problem.trajectory(x)
    cert = certify(problem.robot, problem.scene, trajectory.configurations)
    tried, spent = [samples], cert.time_s
    while repair and not cert.collision_free and len(tried) < 3:
        samples = 2 * samples - 1
        tried.append(samples)
        dense = problem.trajectory(x, samples=samples)
        dense_cert = certify(problem.robot, problem.scene, dense.configurations)
        spent += dense_cert.time_s
        if dense_cert.collision_free:
            trajectory, cert = dense, dense_cert
    record = {"samples_tried": tried, "samples": int(trajectory.configurations.shape[-2]),
              "repaired": len(tried) > 1 and cert.collision_free, "certify_s": spent}
    return trajectory, cert, record


def _warm_starts(problem: PlanningProblem, count: int) -> tuple[np.ndarray, int]:
    """Decision vectors of straight bending-vector motions from the start to goal configurations.

    Every goal configuration of the problem's goal table is a candidate: its
    key frames are spaced evenly along the straight line in (u1, v1, u2, v2,
    z_T) from the start (the motion the controller would execute between two
    samples), the goal genes are its segment-1 bend and z_T. The ``count``
    cheapest by the problem's own cost are returned, shape (<= count, D),
    with the number of vectors evaluated to choose them.
    """
    if count <= 0:
        return np.zeros((0, problem.dim)), 0
    goals = problem.goal_frames.configurations  # (G, 5)
    w0 = kin.configuration_to_uv(problem.start)
    wg = kin.configuration_to_uv(goals)
    frac = np.linspace(0.0, 1.0, problem.n_key)[1:-1]  # the free key frames
    w = w0 + frac[None, :, None] * (wg - w0)[:, None, :]  # (G, N - 2, 5)
    keys = kin.uv_to_configuration(w)
    x = np.concatenate([keys.reshape(len(goals), -1), goals[:, [0, 1, 4]]], axis=1)
    x = np.clip(x, problem.bounds[:, 0], problem.bounds[:, 1])
    cost = problem(x)
    return x[np.argsort(cost)[:count]], len(x)


def _search(problem: PlanningProblem, method: str, settings: PlannerSettings, rng: np.random.Generator,
            x0: np.ndarray | None, callback: Callable[[EvolutionResult], bool]) -> EvolutionResult:
    """One CoDE/DE run on ``problem``; ``callback(result) -> bool`` after every generation stops it."""
    assert settings.popsize is not None  # _resolve_settings chose it
    common: dict[str, Any] = {"mutation": settings.mutation, "recombination": settings.recombination,
                              "maxiter": settings.maxiter, "periodic": problem.periodic, "rng": rng,
                              "callback": callback, "strategy": settings.strategy, "x0": x0}
    if method == "code":
        return solve_code(problem, problem.bounds, problem.groups, popsize=settings.popsize, **common)
    return solve_de(problem, problem.bounds, popsize=settings.popsize, **common)


def _candidate(problem: PlanningProblem, res: EvolutionResult, repair: bool) -> _Candidate:
    """The better certified of the search's best vector and its best collision-free one.

    The best vector may carry a penalty (the cost's margin or a collision)
    and still be certified, or not: a certified plan beats a cheaper
    uncertified one, so both are certified when they differ.
    """
    pool = [(res.x, "best")]
    if problem.terms(res.x).collision > 0 and problem.best_feasible is not None:
        pool.append((problem.best_feasible[1], "best collision-free"))
    out, spent = None, 0.0
    for x, selected in pool:
        trajectory, cert, record = _certified(problem, x, repair)
        spent += record["certify_s"]
        fitness = float(problem.terms_of(trajectory).total)
        cand = _Candidate(problem, x, trajectory, cert, fitness, selected, res, record)
        if out is None or cand.rank < out.rank:
            out = cand
    assert out is not None  # the pool holds at least the best vector
    out.repair["certify_s"] = spent  # every certification this search's choice took
    return out


#: Growth of the time since the run's start between two incumbents :class:`_Anytime` certifies
#: (log-spaced certificates: a few dozen per run, whatever its length).
ANYTIME_GROWTH = 1.25


@dataclass
class _Anytime:
    """The progress rows of ``anytime``: per generation, the best certified cost so far.

    Each generation's row holds its time since the run's start (s) and its
    generation in the current search; its cost is settled after the
    searches, so that certifying does not slow them: a search's best vector
    is kept at the generations where its cost fell, once the time has grown
    by :data:`ANYTIME_GROWTH` since the last one kept, and at the search's
    end; every kept vector is then certified (:func:`_certified`, without
    repair), and a row's cost is the lowest eq. (20) cost of the vectors
    kept up to it that certify and reach the goal (None before the first).
    """

    t0: float
    #: (time s, generation) of every generation, and the row index each kept vector belongs to.
    rows: list[tuple[float, int]] = field(default_factory=list)
    kept: list[tuple[int, PlanningProblem, np.ndarray]] = field(default_factory=list)
    last: tuple[float, float] = (0.0, np.inf)  # time and cost of the current search's last kept vector

    def see(self, problem: PlanningProblem, res: EvolutionResult, end: bool = False) -> None:
        """Add generation ``res`` of a search on ``problem`` (``end``: its result, no new row)."""
        t = time.perf_counter() - self.t0
        if not end:
            self.rows.append((t, int(res.nit)))
        if end or (res.fun < self.last[1] and t >= ANYTIME_GROWTH * self.last[0]):
            self.kept.append((len(self.rows) - 1, problem, np.array(res.x, dtype=float)))
            self.last = (0.0, np.inf) if end else (t, float(res.fun))  # end: the next search starts anew

    def certified_rows(self, written: float | None) -> list[tuple[float, int, float | None]]:
        """The rows (time s, generation, best certified cost or None), certifying the kept vectors;
        ``written``: the cost of the run's plan when certified (its last search's, maybe repaired)."""
        cost_at = np.full(len(self.rows), np.inf)
        if written is not None and len(cost_at):
            cost_at[-1] = written
        for row, problem, x in self.kept:
            trajectory, cert, _ = _certified(problem, x, repair=False)
            reached = np.linalg.norm(trajectory.tip_path[-1] - problem.goal) <= GOAL_TOLERANCE_MM
            if cert.collision_free and reached and row >= 0:
                cost_at[row] = min(cost_at[row], float(problem.terms_of(trajectory).total))
        best = np.minimum.accumulate(cost_at) if len(cost_at) else cost_at
        return [(t, n, float(c) if np.isfinite(c) else None)
                for (t, n), c in zip(self.rows, best, strict=True)]


def plan_evolutionary(robot: Robot, scene: Scene, method: str = "code", *, preset: str = "default",
                      rng: int | np.random.Generator | None = None,
                      progress: Callable[[float, str], None] | None = None,
                      time_budget_s: float | None = None,
                      callback: Callable[[EvolutionResult], bool | None] | None = None,
                      anytime: bool = False, **options: Any) -> Plan:
    """Plan with CoDE (``method="code"``) or DE (``"de"``) on the eq. (20) cost.

    Parameters
    ----------
    robot, scene
    method : {"code", "de"}
    preset : {"default", "paper"}
        The settings every option not given takes (:data:`PRESETS`).
    rng : None, int or Generator
    progress : callable, optional
        ``progress(fraction, text)`` after every generation.
    time_budget_s : float, optional
        Wall time for the searches, s (the default preset: 5 s; the paper
        preset: none, one full search). Restarts stop when it runs out; the
        search under way stops at the end of its generation. Same seed, same
        plan, unless the budget is what ended a search (as for RRT*: a
        wall-clock limit depends on the machine); a budget the searches do
        not reach, or the paper preset, makes a run repeatable.
    callback : callable, optional
        ``callback(intermediate_result) -> bool`` of the solver; True stops early.
    anytime : bool
        Record the certified anytime curve in ``info["progress"]``: per
        generation, (time since the call s, generation of the current
        search, best certified eq. (20) cost so far or None). The costs are
        settled after the searches, so that certifying does not slow them
        (and is not in ``time_s``): each search's best vector is certified
        at log-spaced generations where it improved (:data:`ANYTIME_GROWTH`)
        and at its end; ``info["anytime_certify_s"]`` is the time it took.
    **options
        Override the preset: any field of :class:`PlannerSettings` (None
        keeps the preset's value); a ``key_frames`` given holds for the
        restarts too. InputError naming an unknown one.

    Returns
    -------
    Plan
        The best certified plan of the searches, or, when none is
        certified, the candidate that fails the certificate least
        (``collision_free`` false). ``metrics["fitness"]`` is the cost of the
        written plan (same decoding and IK the search scored); ``info`` holds
        the solver's numbers, every cost term, each attempt, the repair and
        ``settings`` (the preset and every value used).
    """
    settings, time_budget_s = _resolve_settings(method, preset, time_budget_s, options)
    t0 = time.perf_counter()
    seed = rng if isinstance(rng, int) and not isinstance(rng, bool) else None
    recorder = _Anytime(t0) if anytime else None
    best, attempts, evaluations = _searches(robot, scene, method, settings, np.random.default_rng(rng),
                                            _Clock(t0, time_budget_s), _Hooks(progress, callback, recorder))
    time_s = time.perf_counter() - t0  # the certified progress rows are settled after it
    info = _plan_info(best, attempts, preset, settings, time_budget_s)
    if recorder is not None:
        info["progress"] = [list(row) for row in recorder.certified_rows(best.fitness if best.ok else None)]
        info["anytime_certify_s"] = time.perf_counter() - t0 - time_s
    return Plan.build(method, seed, robot, scene, best.problem.decode(best.x), best.trajectory.configurations,
                      fitness=best.fitness, time_s=time_s, evaluations=evaluations,
                      history=best.result.history, certificate=best.certificate, info=info)


@dataclass(frozen=True)
class _Hooks:
    """What a run reports per generation: ``progress(fraction, text)``, the user's ``callback`` and
    the certified progress rows' recorder (each None when not asked for)."""

    progress: Callable[[float, str], None] | None
    callback: Callable[[EvolutionResult], bool | None] | None
    recorder: _Anytime | None


def _searches(robot: Robot, scene: Scene, method: str, settings: PlannerSettings, rng: np.random.Generator,
              clock: _Clock, hooks: _Hooks) -> tuple[_Candidate, list[dict[str, Any]], int]:
    """The run's searches: one without a budget (the paper preset), else restarts until a certified
    plan or the budget's end. Returns the best candidate, every attempt's record and the evaluations."""
    q0, q_goal = endpoint_configurations(robot, scene)
    assert scene.goal is not None  # endpoint_configurations raised ConfigError otherwise
    schedule = [int(settings.key_frames), *(int(n) for n in settings.restart_key_frames)]
    attempts: list[dict[str, Any]] = []
    best: _Candidate | None = None
    evaluations = 0
    while True:
        n_key = schedule[len(attempts) % len(schedule)]
        problem = PlanningProblem(robot, scene, q0, scene.goal, goal_configuration=q_goal, key_frames=n_key,
                                  samples=settings.samples, weights=settings.weights,
                                  penalty_per=settings.penalty_per, margin_mm=settings.margin_mm)
        x0, n_warm = _warm_starts(problem, int(settings.warm_starts))
        stopped: list[bool] = []
        report = _reporter(settings, clock, len(attempts), hooks, stopped, problem)
        res = _search(problem, method, settings, rng, x0 if len(x0) else None, report)
        if hooks.recorder is not None:
            hooks.recorder.see(problem, res, end=True)
        evaluations += res.nfev + n_warm
        cand = _candidate(problem, res, settings.repair)
        attempts.append({"key_frames": n_key, "warm_starts": int(len(x0)), "nit": res.nit, "nfev": res.nfev,
                         "fitness": cand.fitness, "certified_clearance_mm": cand.certificate.min_clearance_mm,
                         "ok": cand.ok, "selected": cand.selected, "repair": cand.repair})
        if best is None or cand.rank < best.rank:
            best = cand
        if best.ok or clock.out_of_time(always=True) or stopped or not settings.restart_key_frames:
            return best, attempts, evaluations


def _resolve_settings(method: str, preset: str, time_budget_s: float | None,
                      options: Mapping[str, object]) -> tuple[PlannerSettings, float | None]:
    """The settings of a search (the preset with ``options``) and its time budget; InputError for a
    bad method, preset or value, naming it."""
    if method not in ("code", "de"):
        raise InputError(f"unknown evolutionary method {method!r} (valid: 'code', 'de')")
    settings = get_preset(preset).with_options(options, method)
    key_frames = options.get("key_frames")
    if key_frames is not None and options.get("restart_key_frames") is None:
        # A key-frame count asked for holds for every search, restarts included.
        restarts = (int(settings.key_frames),) if settings.restart_key_frames else ()
        settings = replace(settings, restart_key_frames=restarts)
    if settings.patience is not None and int(settings.patience) < 1:
        raise InputError(f"patience must be >= 1 generation or None, got {settings.patience}")
    if settings.popsize is None:
        settings = replace(settings, popsize=int(TABLE1["popsize"]) * (1 if method == "code" else 2))
    if time_budget_s is None:
        time_budget_s = settings.time_budget_s
    if time_budget_s is not None and not 0 < time_budget_s < float("inf"):
        raise InputError(f"time_budget_s must be a finite number > 0, got {time_budget_s}")
    return settings, time_budget_s


@dataclass(frozen=True)
class _Clock:
    """The searches' start (``time.perf_counter``) and time budget, s (None: no budget)."""

    t0: float
    budget_s: float | None

    def fraction(self) -> float:
        """Share of the budget spent (0 without one)."""
        return 0.0 if self.budget_s is None else (time.perf_counter() - self.t0) / self.budget_s

    def out_of_time(self, always: bool = False) -> bool:
        """Whether the budget is spent; without one, ``always`` (for the restarts: no budget, one search)."""
        if self.budget_s is None:
            return always
        return time.perf_counter() >= self.t0 + float(self.budget_s)


def _reporter(settings: PlannerSettings, clock: _Clock, done: int, hooks: _Hooks, stopped: list[bool],
              problem: PlanningProblem) -> Callable[[EvolutionResult], bool]:
    """The solver's per-generation callback of search ``done + 1`` on ``problem``: reports progress,
    and stops the search when the user's callback asks (recorded in ``stopped``), time is out or it
    converged."""
    def report(res: EvolutionResult) -> bool:
        if hooks.progress is not None:
            frac = max(res.nit / max(settings.maxiter, 1), clock.fraction())
            hooks.progress(min(frac, 1.0), f"search {done + 1}, generation {res.nit}, best {res.fun:.1f}")
        if hooks.recorder is not None:
            hooks.recorder.see(problem, res)
        if hooks.callback is not None and hooks.callback(res):
            stopped.append(True)
        return bool(stopped) or clock.out_of_time() or _converged(res.history, settings.patience)

    return report


def _plan_info(best: _Candidate, attempts: list[dict[str, Any]], preset: str, settings: PlannerSettings,
               time_budget_s: float | None) -> dict[str, Any]:
    """The ``info`` of an evolutionary plan (the chosen search's numbers, every attempt, the settings)."""
    res, terms = best.result, best.problem.terms_of(best.trajectory)
    return {
        "solver": {"nit": res.nit, "nfev": res.nfev, "success": res.success, "message": res.message,
                   "optimiser_fitness": res.fun, "timings": res.timings},
        "selected": best.selected,
        "cost_terms": {"tip_path_length": float(terms.length), "uniformity": float(terms.uniformity),
                       "turning_rad": float(terms.turning), "collision_penalty": float(terms.collision)},
        "ik_error_mm": float(best.trajectory.ik_error),
        "attempts": attempts,
        "repair": best.repair,
        "certify_s": float(sum(a["repair"]["certify_s"] for a in attempts)),
        "settings": _settings_record(preset, settings, time_budget_s, best.problem.n_key),
    }


def _converged(history: np.ndarray, patience: int | None, rel_tol: float = 1e-3) -> bool:
    """Whether the best cost gained under ``rel_tol`` (relative) in the last ``patience`` generations.

    DE's last generations polish a settled path by fractions of a millimetre;
    the default preset spends that time on a restart instead, when one is needed.
    """
    if patience is None or len(history) <= patience:
        return False
    old, new = history[-patience - 1], history[-1]
    return bool(np.isfinite(old) and old - new <= rel_tol * abs(old))


def _settings_record(preset: str, settings: PlannerSettings, time_budget_s: float | None,
                     key_frames: int) -> dict[str, Any]:
    """Every setting a plan was made with, as plan files record it (``info.settings``)."""
    w = settings.weights
    out = {k: getattr(settings, k) for k in settings.options() if k not in ("weights", "time_budget_s")}
    out.update({"preset": preset, "key_frames": key_frames, "initial_key_frames": settings.key_frames,
                "restart_key_frames": list(settings.restart_key_frames), "time_budget_s": time_budget_s,
                "weights": {"eta": w.eta, "angle": w.angle, "penalty": w.penalty, "depth": w.depth,
                            "curvature": w.curvature}})
    return out


def plan_code(robot: Robot, scene: Scene, rng: int | np.random.Generator | None = None,
              progress: Callable[[float, str], None] | None = None,
              **options: Any) -> Plan:
    """CoDE planning (the paper's method); options of :func:`plan_evolutionary`."""
    return plan_evolutionary(robot, scene, "code", rng=rng, progress=progress, **options)


def plan_de(robot: Robot, scene: Scene, rng: int | np.random.Generator | None = None,
            progress: Callable[[float, str], None] | None = None,
            **options: Any) -> Plan:
    """Standard DE planning (the paper's baseline); options of :func:`plan_evolutionary`."""
    return plan_evolutionary(robot, scene, "de", rng=rng, progress=progress, **options)


#: Planning methods by name (``plan --method``): the paper's two, then the OMPL baselines (lazy): the
#: paper's workspace RRT* and OMPL's other planners on its problem, then the configuration-space ones.
METHODS: Registry[Callable[..., Plan]] = Registry("planning method")
METHODS.add("code", plan_code)
METHODS.add("de", plan_de)
METHODS.add("rrtstar", "tdcr_planner.planning.rrtstar:plan_rrtstar")
for _name in ("informedrrtstar", "sorrtstar", "bitstar", "prmstar", "fmt", "bfmt", "aorrtc"):
    METHODS.add(_name, f"tdcr_planner.planning.ompl_planners:plan_{_name}")
for _name in ("cspace-rrtstar", "cspace-rrtconnect", "cspace-bitstar"):
    METHODS.add(_name, f"tdcr_planner.planning.cspace:plan_{_name.replace('-', '_')}")

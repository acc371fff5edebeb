"""Campaign results in OMPL's benchmark database (SQLite), written by the client alone.

The schema is the one OMPL's ``ompl_benchmark_statistics`` script creates
(``readBenchmarkLog`` in ``ompl/_benchmark_statistics.py`` of OMPL 2.0.2,
the same in the 2.0.1 Python package this project installs): tables
``experiments``, ``plannerConfigs``, ``enums``, ``runs`` and ``progress``
with its base columns, the run properties added as columns the way the
script adds them (``ALTER TABLE runs ADD <name> <TYPE>``, the names of OMPL's
``Benchmark.cpp`` properties with spaces as underscores), the ``status``
enum of ``ompl::base::PlannerStatus``, and the experiment properties as
extra ``experiments`` columns. Planner Arena and the script's
``computeViews`` read it as they read OMPL's own.

Mapping (lengths mm, times s):

* ``experiments``: one row per scene (and robot): ``name`` the scene's name,
  ``setup`` its TOML and the robot's, ``timelimit`` the campaign's time
  budget (NULL: each method's own), ``memorylimit`` 0 (none), ``runcount``
  seeds per method, ``totaltime`` the summed wall time of its runs,
  ``version`` "tdcr-planner X.Y.Z"; extra columns ``scene_hash`` and
  ``robot_hash`` (:func:`~tdcr_planner.campaign.spec.content_hash`).
* ``plannerConfigs``: ``name`` as ``--methods`` writes it (``code:preset=paper``),
  ``settings`` its options as JSON.
* ``runs``: OMPL's ``time``, ``status`` (ENUM), ``solved`` (a success:
  certified collision-free, goal within 0.5 mm, valid by the method),
  ``approximate_solution`` (a plan that is not a success),
  ``solution_length`` (tip path), ``solution_clearance`` (certified),
  ``solution_difference`` (goal error), ``solution_segments``,
  ``correct_solution`` and ``correct_solution_strict`` (certified
  collision-free: the certificate covers the continuous motion),
  ``graph_states`` (tree nodes of the OMPL methods), ``memory``,
  ``solution_smoothness`` and ``valid_segment_fraction`` (NULL: not
  measured; OMPL's smoothness is not our gamma). Ours: ``certified_clearance``,
  ``gamma`` (curvature std of the tip path, 1/mm), ``goal_error``,
  ``plan_path`` (the plan file, relative to the database's folder),
  ``fitness``, ``seed``, ``run_key`` (unique), ``attempts``, ``error``, ``host``.
* ``progress``: for CoDE/DE, per generation: ``time`` since the run's start,
  ``iterations`` (generation of the current search) and ``best_cost``, the
  lowest eq. (20) cost of the run's incumbents certified so far (collision
  free over the continuous motion, goal reached; NULL before the first;
  ``anytime`` of :func:`~tdcr_planner.planning.planner.plan_evolutionary`);
  for the OMPL methods, about every half second of the search
  (at its end for a planner that cannot resume): ``time``, ``iterations``
  (NULL for a planner that counts none) and ``best_cost``, the cost of the
  best exact path so far in the planner's own objective (tip path length mm
  in workspace, weighted bending-vector length rad in configuration space;
  NULL before the first; not certified: the run's plan is).
* ``failed_attempts`` (ours): a worker death or a timeout that was retried.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import socket
import sqlite3
from pathlib import Path
from typing import Any, cast

from ..errors import ConfigError
from ..io.campaign_records import RunRow
from .spec import RunSpec
from .worker import PlannerStatus, RunOutcome

__all__ = ["ResultsDB", "OMPL_RUN_COLUMNS", "OUR_RUN_COLUMNS", "STATUS_NAMES"]

#: OMPL's base schema, verbatim from ``readBenchmarkLog`` (OMPL 2.0.2).
_OMPL_SCHEMA = """CREATE TABLE IF NOT EXISTS experiments
    (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512),
    totaltime REAL, timelimit REAL, memorylimit REAL, runcount INTEGER,
    version VARCHAR(128), hostname VARCHAR(1024), cpuinfo TEXT,
    date DATETIME, seed VARCHAR(24), setup TEXT);
    CREATE TABLE IF NOT EXISTS plannerConfigs
    (id INTEGER PRIMARY KEY AUTOINCREMENT,
    name VARCHAR(512) NOT NULL, settings TEXT);
    CREATE TABLE IF NOT EXISTS enums
    (name VARCHAR(512), value INTEGER, description TEXT,
    PRIMARY KEY (name, value));
    CREATE TABLE IF NOT EXISTS runs
    (id INTEGER PRIMARY KEY AUTOINCREMENT, experimentid INTEGER, plannerid INTEGER,
    FOREIGN KEY (experimentid) REFERENCES experiments(id) ON DELETE CASCADE,
    FOREIGN KEY (plannerid) REFERENCES plannerConfigs(id) ON DELETE CASCADE);
    CREATE TABLE IF NOT EXISTS progress
    (runid INTEGER, time REAL, PRIMARY KEY (runid, time),
    FOREIGN KEY (runid) REFERENCES runs(id) ON DELETE CASCADE)"""

#: ``ompl::base::PlannerStatus::asString()`` for each status value (ABORT, INFEASIBLE: its default text).
STATUS_NAMES = ("Unknown status", "Invalid start", "Invalid goal", "Unrecognized goal type", "Timeout",
                "Approximate solution", "Exact solution", "Crash", "Unknown status", "Unknown status")

#: Run properties of OMPL's Benchmark.cpp (geometric planners, no simplification), column -> type.
OMPL_RUN_COLUMNS = {"time": "REAL", "memory": "REAL", "status": "ENUM", "solved": "BOOLEAN",
                    "valid_segment_fraction": "REAL", "approximate_solution": "BOOLEAN",
                    "solution_difference": "REAL", "solution_length": "REAL", "solution_smoothness": "REAL",
                    "solution_clearance": "REAL", "solution_segments": "INTEGER",
                    "correct_solution": "BOOLEAN", "correct_solution_strict": "BOOLEAN",
                    "graph_states": "INTEGER"}
#: Our run columns.
OUR_RUN_COLUMNS = {"certified_clearance": "REAL", "gamma": "REAL", "goal_error": "REAL", "plan_path": "TEXT",
                   "fitness": "REAL", "seed": "INTEGER", "run_key": "TEXT", "attempts": "INTEGER",
                   "error": "TEXT", "host": "TEXT"}
_EXPERIMENT_COLUMNS = {"scene_hash": "TEXT", "robot_hash": "TEXT"}
_PROGRESS_COLUMNS = {"iterations": "INTEGER", "best_cost": "REAL"}


def _add_columns(cur: sqlite3.Cursor, table: str, columns: dict[str, str]) -> None:
    """Add the missing columns, as OMPL's script adds run properties (``ALTER TABLE ... ADD``)."""
    have = {row[1] for row in cur.execute(f"PRAGMA table_info({table})")}
    for name, kind in columns.items():
        if name not in have:
            cur.execute(f"ALTER TABLE {table} ADD {name} {kind}")


def _cpuinfo() -> str:
    """Processor model and core count of this machine, as a line."""
    model = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model or 'unknown processor'}, {os.cpu_count()} cores"


class ResultsDB:
    """A campaign's SQLite database (one writer: the campaign's client process).

    Parameters
    ----------
    path : path
        The database file; created with OMPL's schema when missing.

    Every :meth:`record` is its own transaction, committed before it returns:
    a killed campaign loses only the runs still in flight.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise ConfigError(f"--db {self.path}: is a folder; give a database file name")
        if not self.path.parent.exists():
            raise ConfigError(f"--db {self.path}: the folder {self.path.parent} does not exist")
        try:
            self.conn = sqlite3.connect(self.path)
            # a damaged page may sit where only a later read or write meets it, mid-campaign
            problem = self.conn.execute("PRAGMA quick_check(1)").fetchone()[0]
            if problem != "ok":
                raise sqlite3.DatabaseError("damaged: " + " ".join(str(problem).split()))
            self.conn.execute("PRAGMA foreign_keys = ON")
            self._create()
        except sqlite3.DatabaseError as exc:
            raise ConfigError(f"--db {self.path}: not a results database ({exc})") from None

    def _create(self) -> None:
        with self.conn:
            cur = self.conn.cursor()
            cur.executescript(_OMPL_SCHEMA)
            _add_columns(cur, "experiments", _EXPERIMENT_COLUMNS)
            _add_columns(cur, "runs", {**OMPL_RUN_COLUMNS, **OUR_RUN_COLUMNS})
            _add_columns(cur, "progress", _PROGRESS_COLUMNS)
            cur.execute("CREATE UNIQUE INDEX IF NOT EXISTS runs_run_key ON runs(run_key)")
            cur.execute("""CREATE TABLE IF NOT EXISTS failed_attempts
                (id INTEGER PRIMARY KEY AUTOINCREMENT, run_key TEXT, experimentid INTEGER, plannerid INTEGER,
                attempt INTEGER, status ENUM, error TEXT, date DATETIME)""")
            if cur.execute("SELECT COUNT(*) FROM enums WHERE name = 'status'").fetchone()[0] == 0:
                cur.executemany("INSERT INTO enums VALUES ('status', ?, ?)", list(enumerate(STATUS_NAMES)))

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> ResultsDB:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ reading
    def finished_keys(self) -> set[str]:
        """Run keys that have a result (what ``--resume`` skips)."""
        return {row[0] for row in self.conn.execute("SELECT run_key FROM runs WHERE run_key IS NOT NULL")}

    def count_runs(self) -> int:
        return int(self.conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def rows(self) -> list[RunRow]:
        """Every run with its planner configuration's name (``planner``) and scene (``scene``), method by
        method in the order the campaign named them (``--methods``), then in the order they finished
        (:class:`~tdcr_planner.io.campaign_records.RunRow`: every column, None where NULL)."""
        cur = self.conn.execute("""SELECT plannerConfigs.name AS planner, experiments.name AS scene, runs.*
            FROM runs JOIN plannerConfigs ON plannerConfigs.id = runs.plannerid
            JOIN experiments ON experiments.id = runs.experimentid ORDER BY plannerConfigs.id, runs.id""")
        names = [d[0] for d in cur.description]
        return [cast(RunRow, dict(zip(names, row, strict=True))) for row in cur]

    def progress(self) -> dict[int, list[tuple[float, int | None, float | None]]]:
        """The progress table by run: ``runs.id`` -> its rows (time s, iterations, best cost or None)."""
        out: dict[int, list[tuple[float, int | None, float | None]]] = {}
        for run_id, t, n, cost in self.conn.execute(
                "SELECT runid, time, iterations, best_cost FROM progress ORDER BY runid, time"):
            out.setdefault(int(run_id), []).append((float(t), n, cost))
        return out

    def planner_names(self) -> list[str]:
        """Planner configurations in the order they were first used."""
        return [r[0] for r in self.conn.execute("SELECT name FROM plannerConfigs ORDER BY id")]

    # ------------------------------------------------------------------ writing
    def experiment_id(self, spec: RunSpec, runcount: int) -> int:
        """The experiments row of ``spec``'s scene and robot, created when missing."""
        scene_hash, robot_hash = spec.scene_hash, spec.robot_hash
        row = self.conn.execute("SELECT id, runcount FROM experiments WHERE scene_hash = ? "
                                "AND robot_hash = ?", (scene_hash, robot_hash)).fetchone()
        with self.conn:
            if row is not None:
                if runcount > (row[1] or 0):
                    self.conn.execute("UPDATE experiments SET runcount = ? WHERE id = ?", (runcount, row[0]))
                return int(row[0])
            from .. import __version__
            from ..model.robot import Robot
            from ..world.scene import Scene

            scene = Scene.from_dict(spec.scene, name=spec.scene.get("name", "scene"))
            setup = f"# scene\n{scene.to_toml()}\n# robot\n{Robot.from_dict(spec.robot).to_toml()}"
            cur = self.conn.execute(
                "INSERT INTO experiments (name, totaltime, timelimit, memorylimit, runcount, version, "
                "hostname, cpuinfo, date, seed, setup, scene_hash, robot_hash) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (scene.name, 0.0, spec.time_budget_s, 0.0, runcount, f"tdcr-planner {__version__}",
                 socket.gethostname(), _cpuinfo(), _now(), str(spec.seed), setup, scene_hash, robot_hash))
            return _rowid(cur)

    def planner_id(self, spec: RunSpec) -> int:
        """The plannerConfigs row of ``spec``'s method configuration (found by name and settings, as OMPL)."""
        name, settings = spec.method.name, json.dumps(spec.options, sort_keys=True)
        row = self.conn.execute("SELECT id FROM plannerConfigs WHERE name = ? AND settings = ?",
                                (name, settings)).fetchone()
        if row is not None:
            return int(row[0])
        with self.conn:
            cur = self.conn.execute("INSERT INTO plannerConfigs (name, settings) VALUES (?, ?)",
                                    (name, settings))
        return _rowid(cur)

    def record_failed_attempt(self, spec: RunSpec, experiment: int, planner: int, attempt: int,
                              status: PlannerStatus, error: str) -> None:
        """A retried attempt (worker death, timeout)."""
        with self.conn:
            self.conn.execute("INSERT INTO failed_attempts (run_key, experimentid, plannerid, attempt, "
                              "status, error, date) VALUES (?,?,?,?,?,?,?)",
                              (spec.key, experiment, planner, attempt, int(status), error, _now()))

    def record(self, spec: RunSpec, outcome: RunOutcome, experiment: int, planner: int, attempts: int,
               plan_path: str | None) -> int:
        """Write one finished run (and its progress rows) in one transaction; returns its ``runs.id``."""
        m = outcome.metrics
        plan = outcome.plan
        has_plan = plan is not None
        segments = nodes = None
        if plan is not None:
            segments, nodes = len(plan.configurations) - 1, plan.info.get("nodes")
        values = {
            "experimentid": experiment, "plannerid": planner, "time": outcome.time_s,
            "status": int(outcome.status), "solved": int(outcome.solved),
            "approximate_solution": int(not outcome.solved) if has_plan else None,
            "solution_difference": m.get("goal_error_mm"), "solution_length": m.get("tip_path_length_mm"),
            "solution_clearance": m.get("min_clearance_mm"),
            "solution_segments": segments,
            "correct_solution": int(bool(m["collision_free"])) if has_plan else None,
            "correct_solution_strict": int(bool(m["collision_free"])) if has_plan else None,
            "graph_states": nodes,
            "certified_clearance": m.get("min_clearance_mm"), "gamma": m.get("curvature_std"),
            "goal_error": m.get("goal_error_mm"), "plan_path": plan_path, "fitness": m.get("fitness"),
            "seed": spec.seed, "run_key": spec.key, "attempts": attempts, "error": outcome.error,
            "host": outcome.host,
        }
        values = {k: _finite(v) for k, v in values.items()}
        cols = ", ".join(values)
        with self.conn:
            cur = self.conn.execute(f"INSERT INTO runs ({cols}) VALUES ({', '.join('?' * len(values))})",
                                    list(values.values()))
            run_id = _rowid(cur)
            self.conn.executemany("INSERT OR IGNORE INTO progress (runid, time, iterations, best_cost) "
                                  "VALUES (?,?,?,?)",
                                  [(run_id, t, n, _finite(c)) for t, n, c in outcome.progress])
            self.conn.execute("UPDATE experiments SET totaltime = totaltime + ? WHERE id = ?",
                              (outcome.time_s, experiment))
        return run_id


def _rowid(cur: sqlite3.Cursor) -> int:
    """The id of the row the cursor just inserted."""
    if cur.lastrowid is None:  # pragma: no cover - sqlite3 sets it after every INSERT
        raise RuntimeError("sqlite3 gave no row id for an INSERT")
    return int(cur.lastrowid)


def _finite(value: Any) -> Any:
    """NULL for NaN and infinities (as OMPL's script stores "nan" and "inf")."""
    if isinstance(value, float) and not (value == value and abs(value) != float("inf")):
        return None
    return value


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M:%S")

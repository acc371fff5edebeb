"""tdcr-planner: plan and execute collision-free motion of two-segment tendon-driven continuum robots.

The public API, in the shape of scipy and filterpy: plain functions over a
few data classes.

>>> import tdcr_planner as tp
>>> robot = tp.load_robot()                      # or tp.load_robot("robot.toml")
>>> scene = tp.load_scene("case3")               # or a scene file
>>> p = tp.plan(robot, scene, rng=0)             # doctest: +SKIP
>>> p.ok, p.metrics.min_clearance_mm             # doctest: +SKIP
(True, 2.08...)
>>> run = tp.simulate(p, refiner="mpc", seed=0)  # doctest: +SKIP
>>> run.summary().result                         # doctest: +SKIP
'safe'

- ``Robot``, ``load_robot``: the robot model and its file (``[plant]`` checked too).
- ``Scene``, ``load_scene``: obstacles, clearance, start and goal.
- ``plan``: plan a motion (``method="code"``, the paper's CoDE, ``preset="default"``).
- ``Plan``, ``PlanMetrics``: a plan file and its certified metrics (``plan.ok``).
- ``certify``, ``Certificate``: a lower bound on a motion's continuous clearance.
- ``simulate``, ``SimulationSettings``, ``RunResult``, ``RunSummary``: the closed loop on a
  simulated or real robot.
- ``ClosedLoop``, ``LoopSettings``, ``RunRecorder``: the closed loop stepped by hand
  (``start()``, ``step()``, ``finish()``) and what records it.
- ``move``, ``MoveResult``: bring a robot to a plan's start along a certified, rate-limited motion.
- ``view``: the interactive 3D page (HTML) of a plan or a run.
- ``ShapeEstimator``: the UKF shape estimate from tip pose and encoders.
- ``CalibratedEstimator``, ``ShapeModel``, ``load_shape_model``: the UKF over a calibrated shape
  model, the model (``model.toml`` from ``tdcr-planner calibrate``) and its reader (what
  ``--shape-model`` takes: ``"paper"`` or a path).
- ``run_campaign``: plan many scenes with many methods and seeds into OMPL's results database.
- ``METHODS``, ``CONTROLLERS``, ``PRESETS``, ``LINKS``: what ``method=``, ``refiner=``, ``preset=``,
  ``link=`` accept (``LINKS``: robot links by URL scheme, ``sim`` and ``udp``; add your own).

Names are imported on first use, so ``import tdcr_planner`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .errors import ConfigError, InputError, NotCertifiedError, UnreachableError
from .robot import PAPER_GOAL, PAPER_START, Robot

if TYPE_CHECKING:
    from .campaign import run_campaign
    from .control import CONTROLLERS
    from .control.loop import ClosedLoop, LoopSettings, RunRecorder, RunResult, RunSummary
    from .estimation.calibrated import CalibratedEstimator, ShapeModel, load_shape_model
    from .estimation.ukf import ShapeEstimator
    from .link import LINKS
    from .pipeline import SimulationSettings, load_robot, simulate, view
    from .planning.certify import Certificate, certify
    from .planning.plan import Plan, PlanMetrics
    from .planning.planner import METHODS, PRESETS, plan
    from .reposition import MoveResult, move
    from .scene import Scene, load_scene

__version__ = "0.1.0"

#: Public name -> module that defines it (imported by :func:`__getattr__` on first use).
_LAZY = {
    "Scene": "scene", "load_scene": "scene",
    "plan": "planning.planner", "METHODS": "planning.planner", "PRESETS": "planning.planner",
    "Plan": "planning.plan", "PlanMetrics": "planning.plan",
    "certify": "planning.certify", "Certificate": "planning.certify",
    "simulate": "pipeline", "load_robot": "pipeline", "view": "pipeline", "SimulationSettings": "pipeline",
    "RunResult": "control.loop", "RunSummary": "control.loop", "ClosedLoop": "control.loop",
    "LoopSettings": "control.loop", "RunRecorder": "control.loop",
    "LINKS": "link",
    "move": "reposition", "MoveResult": "reposition",
    "CONTROLLERS": "control",
    "ShapeEstimator": "estimation.ukf",
    "CalibratedEstimator": "estimation.calibrated", "ShapeModel": "estimation.calibrated",
    "load_shape_model": "estimation.calibrated",
    "run_campaign": "campaign",
}

__all__ = ["Robot", "load_robot", "Scene", "load_scene", "plan", "Plan", "PlanMetrics", "certify",
           "Certificate", "simulate", "SimulationSettings", "ClosedLoop", "LoopSettings", "RunRecorder",
           "move", "MoveResult", "view", "RunResult", "RunSummary",
           "ShapeEstimator", "CalibratedEstimator", "ShapeModel", "load_shape_model", "run_campaign",
           "METHODS", "PRESETS", "CONTROLLERS", "LINKS", "PAPER_START", "PAPER_GOAL",
           "ConfigError", "InputError", "NotCertifiedError", "UnreachableError"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

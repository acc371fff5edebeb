"""Links between the controller and a robot: in-process simulation or UDP (PROTOCOL.md).

:data:`LINKS` holds the robot links by URL scheme (``run --link``, ``move --link``,
``simulate(link=...)``): ``sim`` (the in-process simulated robot) and ``udp``
(``udp://HOST:PORT``). A factory is called as ``factory(url, robot, period=..., start=...,
seed=..., **options)`` and returns a :class:`~tdcr_planner.link.base.RobotLink`, not yet open:
``start`` is the actuation (5,) mm the robot is to be at (a plan's start; None when ``move``
reads where it is), ``seed`` seeds a simulated robot, ``options`` are the link's own (``plant``
of ``sim``, ``key`` of ``udp``).

>>> from tdcr_planner.link import LINKS, link_scheme
>>> LINKS.names(), link_scheme("udp://127.0.0.1:47600")
(('sim', 'udp'), 'udp')
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ..errors import InputError
from ..registry import Registry

if TYPE_CHECKING:
    import numpy as np

    from ..model.robot import Robot
    from .base import RobotLink

__all__ = ["LINKS", "link_scheme", "open_robot_link"]

#: Robot links by URL scheme: ``factory(url, robot, *, period, start, seed, **options) -> RobotLink``.
LINKS: Registry[Callable[..., RobotLink]] = Registry("link")
LINKS.add("sim", "tdcr_planner.link.sim:sim_link")
LINKS.add("udp", "tdcr_planner.link.udp:link_from_url")


def link_scheme(url: str) -> str:
    """The scheme of a link URL: ``"udp"`` of ``"udp://HOST:PORT"``, ``"sim"`` of ``"sim"``."""
    return str(url).partition(":")[0]


def open_robot_link(url: str, robot: Robot, *, period: float, start: np.ndarray | None = None,
                    seed: int = 0, **options: Any) -> RobotLink:
    """The link of ``url`` by its scheme (:data:`LINKS`); InputError listing the registered schemes
    for an unknown one, and naming an option the link does not take.

    Parameters
    ----------
    url : str
    robot : Robot
    period : float
        Control period, s.
    start : ndarray, shape (5,), optional
        The actuation the robot is to be at, mm.
    seed : int
        Seed of a simulated robot.
    **options
        The link's own options.
    """
    factory = LINKS[link_scheme(url)]
    params = inspect.signature(factory).parameters
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        own = [n for n, p in params.items() if p.kind is inspect.Parameter.KEYWORD_ONLY
               and n not in ("period", "start", "seed")]
        for name in options:
            if name not in own:
                raise InputError(f"{name} does not apply to link {url!r} (its options: "
                                 f"{', '.join(own) or 'none'})")
    return factory(url, robot, period=period, start=start, seed=seed, **options)

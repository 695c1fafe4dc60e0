"""Reading CommonRoad scenarios (the ``commonroad`` extra): the lanelets of a road.

:func:`read_lanelets` reads a scenario (``.xml`` or ``.pb``) with ``commonroad-io``, chains the
chosen lanelets (``lanelets=[ids]`` in driving order, or ``route=(start, goal)`` along their
successors) and returns their centre and bound vertices, joined, as a :class:`LaneletChain`.
:meth:`lmpcil.road.Track.from_commonroad` hands them to the centreline fit
(:mod:`lmpcil.road.centerline`, described there), which gives the road its curvature and its
own lane width.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataFormatError, InvalidInputError, MissingFileError
from ..mpc.errors import import_optional
from .centerline import (
    DEFAULT_KNOT_SPACING_M,
    DEFAULT_SMOOTHING,
    JOIN_GAP_M,  # consecutive lanelets further apart are not joined [m]
    fit_polyline,
)


@dataclass(frozen=True)
class LaneletChain:
    """The joined vertices of a chain of lanelets, in driving order."""

    center: np.ndarray  # (n, 2)
    left: np.ndarray  # (n, 2)
    right: np.ndarray  # (n, 2)
    closed: bool  # the last lanelet's successors include the first
    lanelets: tuple[int, ...]
    name: str  # "<scenario id> lanelets 1-2-3"
    source: str  # the file name
    #: For each vertex, the lanelet it is taken from and its index among that lanelet's
    #: vertices (for the fit's errors: :meth:`describe_vertex`).
    vertex_lanelet: tuple[int, ...] = ()
    vertex_index: tuple[int, ...] = ()

    def describe_vertex(self, i: int) -> str:
        """Vertex ``i`` of the chain, with the lanelet it is in:
        ``"vertex 57 (vertex 7 of lanelet 2)"``."""
        if not 0 <= i < len(self.vertex_lanelet):
            return f"vertex {i}"
        return f"vertex {i} (vertex {self.vertex_index[i]} of lanelet {self.vertex_lanelet[i]})"


def _open_scenario(path: Path):
    import_optional(
        "commonroad", "commonroad", "reading CommonRoad scenarios (Track.from_commonroad)"
    )
    from commonroad.common.file_reader import CommonRoadFileReader

    if path.suffix.lower() not in (".xml", ".pb"):
        raise DataFormatError(
            f"CommonRoad scenario {str(path)!r}: wrong file extension {path.suffix!r} "
            "(expected '.xml' or '.pb')"
        )
    if not path.is_file():
        raise MissingFileError(f"CommonRoad scenario {str(path)!r} does not exist")
    try:
        scenario, _ = CommonRoadFileReader(str(path)).open()
    except Exception as exc:  # noqa: BLE001 - commonroad-io raises many kinds
        raise DataFormatError(
            f"CommonRoad scenario {str(path)!r} could not be read by commonroad-io: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    return scenario


def _describe(network, limit: int = 20) -> str:
    parts = []
    for ll in sorted(network.lanelets, key=lambda x: x.lanelet_id)[:limit]:
        cv = ll.center_vertices
        length = float(np.hypot(*np.diff(cv, axis=0).T).sum())
        parts.append(f"{ll.lanelet_id} ({length:.0f} m, successors {list(ll.successor)})")
    more = len(network.lanelets) - limit
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def _route(network, start: int, goal: int) -> list[int]:
    """Fewest lanelets from ``start`` to ``goal`` along successors; ``start == goal``: the
    shortest loop through ``start`` (the chain up to the lanelet whose successor it is)."""
    from collections import deque

    prev: dict[int, int | None] = {start: None}
    queue = deque([start])
    while queue:
        cur = queue.popleft()
        for nxt in network.find_lanelet_by_id(cur).successor:
            if nxt == goal:
                path = [cur]
                while (before := prev[path[-1]]) is not None:
                    path.append(before)
                chain = path[::-1]
                return chain if start == goal else [*chain, goal]
            if nxt not in prev:
                prev[nxt] = cur
                queue.append(nxt)
    raise InvalidInputError(
        f"no route along lanelet successors from {start} to {goal}"
        + (" (back to itself: the lanelets do not form a loop)" if start == goal else "")
    )


def _chain(network, lanelets, route) -> list[int]:
    ids = {ll.lanelet_id for ll in network.lanelets}
    if not ids:
        raise InvalidInputError("the scenario has no lanelets")
    if lanelets is not None and route is not None:
        raise InvalidInputError("give lanelets=[...] or route=(start, goal), not both")
    if route is not None:
        if len(route) != 2:
            raise InvalidInputError(f"route must be (start, goal), got {route!r}")
        for r in route:
            if int(r) not in ids:
                raise InvalidInputError(
                    f"route: lanelet {r} is not in the scenario; its lanelets: {_describe(network)}"
                )
        return _route(network, int(route[0]), int(route[1]))
    if lanelets is None:
        if len(ids) == 1:
            return list(ids)
        starts = [ll for ll in network.lanelets if not (set(ll.predecessor) & ids)]
        single = all(len(set(ll.successor) & ids) <= 1 for ll in network.lanelets)
        if single and len(starts) <= 1:
            first = starts[0].lanelet_id if starts else min(ids)
            chain = [first]
            while True:
                nxt = [i for i in network.find_lanelet_by_id(chain[-1]).successor if i in ids]
                if not nxt or nxt[0] == chain[0] or nxt[0] in chain:
                    break
                chain.append(nxt[0])
            if len(chain) == len(ids):
                return chain
        raise InvalidInputError(
            "the scenario's lanelets do not form one chain; choose the road with "
            f"lanelets=[ids in driving order] or route=(start, goal). Its lanelets: "
            f"{_describe(network)}"
        )
    chain = [int(i) for i in lanelets]
    if not chain:
        raise InvalidInputError("lanelets must name at least one lanelet")
    for i in chain:
        if i not in ids:
            raise InvalidInputError(
                f"lanelet {i} is not in the scenario; its lanelets: {_describe(network)}"
            )
    if len(set(chain)) != len(chain):
        raise InvalidInputError(f"lanelets {chain} names a lanelet twice")
    for a, b in zip(chain[:-1], chain[1:], strict=True):
        succ = list(network.find_lanelet_by_id(a).successor)
        if b not in succ:
            raise InvalidInputError(
                f"lanelet {b} does not follow lanelet {a} (its successors are {succ}); give "
                "the lanelets in driving order, each a successor of the one before"
            )
    return chain


def read_lanelets(
    path: str | Path,
    lanelets: Sequence[int] | None = None,
    route: Sequence[int] | None = None,
    closed: bool | None = None,
) -> LaneletChain:
    """The chosen lanelets of a CommonRoad scenario, chained (module docstring).

    Parameters
    ----------
    path : str or Path
        The scenario, ``.xml`` or ``.pb`` (read by ``commonroad-io``; the ``commonroad``
        extra).
    lanelets : sequence of int, optional
        Lanelet ids in driving order, each a successor of the one before.
    route : (int, int), optional
        ``(start, goal)``: the fewest lanelets from ``start`` to ``goal`` along successors;
        ``start == goal`` asks for a loop. Without ``lanelets`` or ``route``, a scenario whose
        lanelets form one chain (or one loop) is taken whole.
    closed : bool, optional
        Default: closed when the last lanelet's successors include the first.

    Raises
    ------
    MissingDependencyError
        Without ``commonroad-io`` (names the extra).
    DataFormatError, MissingFileError
        A file that is not a readable scenario.
    InvalidInputError
        Lanelets not in the scenario or not connected, a scenario whose lanelets branch when
        neither ``lanelets`` nor ``route`` chooses, or lanelets that do not meet.
    """
    p = Path(path)
    scenario = _open_scenario(p)
    network = scenario.lanelet_network
    chain = _chain(network, lanelets, route)
    if closed is None:
        closed = chain[0] in network.find_lanelet_by_id(chain[-1]).successor
    centers: list[np.ndarray] = []
    lefts: list[np.ndarray] = []
    rights: list[np.ndarray] = []
    owner: list[int] = []
    index: list[int] = []
    for k, lid in enumerate(chain):
        ll = network.find_lanelet_by_id(lid)
        cv = np.asarray(ll.center_vertices, dtype=np.float64)
        lv = np.asarray(ll.left_vertices, dtype=np.float64)
        rv = np.asarray(ll.right_vertices, dtype=np.float64)
        if k > 0:
            gap = float(np.hypot(*(cv[0] - centers[-1][-1])))
            if gap > JOIN_GAP_M:
                raise InvalidInputError(
                    f"lanelet {lid} starts {gap:.3g} m from the end of lanelet {chain[k - 1]}; "
                    f"consecutive lanelets must meet (within {JOIN_GAP_M} m)"
                )
            cv, lv, rv = cv[1:], lv[1:], rv[1:]
        first = 0 if k == 0 else 1
        owner += [int(lid)] * cv.shape[0]
        index += list(range(first, first + cv.shape[0]))
        centers.append(cv)
        lefts.append(lv)
        rights.append(rv)
    if closed:
        gap = float(np.hypot(*(centers[-1][-1] - centers[0][0])))
        if gap > JOIN_GAP_M:
            raise InvalidInputError(
                f"the lanelets {chain[0]}..{chain[-1]} do not close: lanelet {chain[-1]} ends "
                f"{gap:.3g} m from the start of lanelet {chain[0]} (at most {JOIN_GAP_M} m for "
                "a loop); give closed=False to drive them as an open road"
            )
    sid = str(getattr(scenario, "scenario_id", p.stem))
    name = f"{sid} lanelets {'-'.join(str(i) for i in chain)}"
    return LaneletChain(
        np.vstack(centers),
        np.vstack(lefts),
        np.vstack(rights),
        bool(closed),
        tuple(chain),
        name if len(name) <= 200 else name[:197] + "...",
        p.name,
        tuple(owner),
        tuple(index),
    )


def fit_commonroad(
    track_type: Any,
    path: str | Path,
    lanelets: Sequence[int] | None = None,
    route: Sequence[int] | None = None,
    *,
    knot_spacing: float = DEFAULT_KNOT_SPACING_M,
    smoothing: float = DEFAULT_SMOOTHING,
    closed: bool | None = None,
) -> Any:
    """A road of ``track_type`` (the :class:`~lmpcil.road.Track` class) from a CommonRoad
    scenario: the lanelets chained (:func:`read_lanelets`) and their vertices fitted
    (:func:`lmpcil.road.centerline.fit_polyline`); :meth:`lmpcil.road.Track.from_commonroad`
    describes the arguments and the errors."""
    chain = read_lanelets(path, lanelets, route, closed)
    return fit_polyline(
        track_type,
        chain.center,
        chain.left,
        chain.right,
        closed=chain.closed,
        name=chain.name,
        knot_spacing=knot_spacing,
        smoothing=smoothing,
        source=chain.source,
        lanelets=chain.lanelets,
        describe_vertex=chain.describe_vertex,
    )


__all__ = ["JOIN_GAP_M", "LaneletChain", "fit_commonroad", "read_lanelets"]

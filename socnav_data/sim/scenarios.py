"""MovingAI scenario files and the grid A* check against their optimal lengths.

`.scen` format: a `version 1` line (`version 1.0` too; other versions are refused), then tab-separated
`bucket map width height start_x start_y goal_x goal_y optimal_length` (x = column, y = row, 0-based from
the top-left). Optimal lengths are for 8-connected moves, diagonals sqrt 2, no corner cutting; they are
rounded, so a match is a relative error of at most 1e-3; they must be finite. A negative optimal length
means "no path" (users' own files; MovingAI's have none). The file must be UTF-8 (ASCII in practice)
text: anything else, a binary file say, is a `MapError` naming the byte offset.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..errors import MapError
from .grid_astar import GridPlanner
from .maps import read_utf8

REL_TOL = 1e-3
KNOWN_VERSIONS = ("1", "1.0")


@dataclass(frozen=True)
class Scenario:
    line: int
    start_rc: tuple[int, int]
    goal_rc: tuple[int, int]
    optimal: float
    map_name: str  # informational: the map given on the command line is the one used


def read_scenarios(path: Path) -> list[Scenario]:
    """Every scenario of a `.scen` file; raises `MapError` naming the line of a malformed one."""
    path = Path(path)
    text = read_utf8(path, "a MovingAI .scen file, 'version 1' then one tab-separated scenario a line")
    # Newlines only (CRLF or LF): str.splitlines would also break at form feeds and the like, and
    # then name the wrong line.
    lines = [ln.rstrip("\r") for ln in text.removesuffix("\n").split("\n")]
    head = lines[0].split() if lines else []
    if not head or head[0].lower() != "version":
        raise MapError(path, "line 1", "expected 'version 1'", "is this a MovingAI .scen file?")
    if len(head) != 2 or head[1] not in KNOWN_VERSIONS:
        got = " ".join(head[1:])[:40] or "no number"
        raise MapError(path, "line 1", f"version '{got}' is not one this reader knows ({', '.join(KNOWN_VERSIONS)})",
                       "only MovingAI's 'version 1' scenario format is supported")
    out = []
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t") if "\t" in line else line.split()
        if len(parts) < 9:
            raise MapError(path, f"line {i}", f"{len(parts)} fields, expected 9 (bucket map width height sx sy gx gy length)")
        try:
            sx, sy, gx, gy = (int(v) for v in parts[4:8])
            opt = float(parts[8])
        except ValueError as exc:
            raise MapError(path, f"line {i}", f"not numbers: {exc}") from exc
        if not math.isfinite(opt):
            raise MapError(path, f"line {i}", f"optimal length '{parts[8][:40]}' is not a finite number",
                           "a negative length means no path")
        out.append(Scenario(i, (sy, sx), (gy, gx), opt, parts[1]))
    return out


@dataclass(frozen=True)
class Outcome:
    scenario: Scenario
    status: str
    length: float
    mismatch: str  # "" when it matches


def check(planner: GridPlanner, scenarios: list[Scenario], progress: bool = False) -> Iterator[Outcome]:
    """Plan every scenario; an outcome says how it compares with the optimal length."""
    for sc in tqdm(scenarios, desc="scenarios", unit="query", disable=None if progress else True, leave=False):
        res = planner.plan(sc.start_rc, sc.goal_rc)
        if sc.optimal < 0:
            bad = "path found where none should be" if res.ok else ""
        elif not res.ok:
            bad = f"no path ({res.status}) where the optimum is {sc.optimal}"
        elif abs(res.length_cells - sc.optimal) > REL_TOL * max(sc.optimal, 1.0):
            bad = f"length {res.length_cells:.6f}, optimum {sc.optimal:.6f}"
        else:
            bad = ""
        yield Outcome(sc, res.status, res.length_cells, bad)


def run_check(free: np.ndarray, scenarios: list[Scenario], progress: bool = False) -> tuple[list[Outcome], float]:
    """(outcomes, queries per second) on a passable grid."""
    planner = GridPlanner(free)
    t = time.perf_counter()
    outcomes = list(check(planner, scenarios, progress))
    dt = time.perf_counter() - t
    return outcomes, (len(outcomes) / dt if dt > 0 else float("inf"))

"""The fusion planner against the grid planners people would use instead, on the shared Moving AI maps.

    python -m bench.peers [--sample 25] [--repeat 3] [--maps ...] [--quick] [--no-write]

In one run, on the same queries (the 200 of each map's .scen file):

  fusion       planner.plan with the defaults (JPS, key nodes, APF); its path is the final smoothed one
  pyastar2d    pyastar2d.astar_path(weights, allow_diagonal=True) (C++ A*)
  skimage      skimage.graph.MCP_Geometric(costs, fully_connected=True).find_costs + traceback (Dijkstra)
  pathfinding  python-pathfinding AStarFinder(diagonal_movement=DiagonalMovement.only_when_no_obstacle)
  networkx     networkx.astar_path on an 8-connected grid graph without corner cutting (diagonal weight
               sqrt 2, euclidean heuristic)

The fast methods (fusion, pyastar2d, skimage) plan all 200 queries of each map; every method, the slow pure
Python ones included, plans a fixed evenly spaced subset of --sample queries per map, so the subset table
compares all of them on the same queries. Methods run interleaved per query. A fast method's time is the
best of --repeat runs, a slow one's a single run. Per-map set-up (our distance field, pyastar2d's weight
array, the MCP object, the pathfinding grid, the networkx graph) is done once before timing and reported
apart; python-pathfinding needs grid.cleanup() before each query, which is timed apart too.

Every path is checked by bench/checker.py (collisions of its segments and corner cuts of its grid moves).
Writes the tables to the "peers" section of docs/benchmarks.md and three plots to docs/figures/
(matplotlib). --quick: 40 queries per map for the fast methods, 5 for the slow, one run each, print only.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

import planner
from bench._report import MAPS, ROOT, require_data, stamp, table, write_section
from bench.checker import corner_cuts, count_collisions
from bench.planner import load_queries

NOTES = """### What the peers are

- **pyastar2d** (C++ A*): the cost of a move is the weight of the cell it enters, for diagonal moves too, so
  its paths are shortest in *number of moves*, not in length (on an empty map, (0, 0) to (9, 3) comes out
  11.07 px instead of 10.24), and it moves diagonally between two blocked cells. Both show in the tables:
  longer than the optimum on open maps, shorter than it (by cutting corners) in the maze.
- **skimage** `MCP_Geometric(fully_connected=True)`: Dijkstra (no heuristic) with diagonal cost sqrt 2, so its
  paths have the optimal length *if* corner cutting were allowed; it is allowed, hence below the optimum.
- **pathfinding** (`AStarFinder`, `DiagonalMovement.only_when_no_obstacle`) and **networkx** (`astar_path` on
  a grid graph with diagonal edges only inside free 2x2 blocks): pure Python, exact 8-connected optimum
  without corner cutting; their lengths equal the `.scen` optima (to 1e-8), which also checks the queries.
- **PythonRobotics** A* and potential-field planners: not run. They are not on PyPI (no package to install
  here), and from their source they are teaching scripts rather than something to call: both import
  matplotlib and draw by default (module-level `show_animation = True`); `AStarPlanner` builds its obstacle
  map by testing every cell against every obstacle point in Python (on AR0500SR about 10^5 cells x 7*10^4
  obstacle cells, ~7*10^9 distance evaluations, before the first query), takes the next node with `min()`
  over the whole open set, and its motion model has diagonal moves with no corner check; the potential-field
  planner computes the potential of every cell against every obstacle point the same way, then descends it
  greedily, which stalls in local minima (the versions we read either loop or stop on an oscillation
  check, without reaching the goal).
"""
FAST = ("fusion", "pyastar2d", "skimage")
SLOW = ("pathfinding", "networkx")
FIGURES = ROOT / "docs" / "figures"
EXAMPLE_MAP = "AR0500SR"
SQRT2 = math.sqrt(2.0)


# --- peers: prepare once per map, then plan(start, goal) -> [x, y] points or None -------------------------

class Fusion:
    name = "fusion"

    def __init__(self, grid: planner.Grid):
        self.grid = grid
        grid.distance_field()  # per-map, shared by all queries (as the service caches it)
        self.last: planner.PlanResult | None = None

    def plan(self, start, goal):
        try:
            self.last = planner.plan(self.grid, start, goal)
        except planner.NoPathError:
            return None
        return self.last.waypoints


class PyAstar2d:
    name = "pyastar2d"

    def __init__(self, grid: planner.Grid):
        import pyastar2d

        self._astar = pyastar2d.astar_path
        self.weights = np.where(grid.free, 1.0, np.inf).astype(np.float32)

    def plan(self, start, goal):
        path = self._astar(self.weights, (start[1], start[0]), (goal[1], goal[0]), allow_diagonal=True)
        return None if path is None else path[:, ::-1]  # (row, col) -> [x, y]


class Skimage:
    name = "skimage"

    def __init__(self, grid: planner.Grid):
        from skimage.graph import MCP_Geometric

        # infinite cost = impassable; the object is built once and reused for every query on the map
        self.mcp = MCP_Geometric(np.where(grid.free, 1.0, np.inf), fully_connected=True)

    def plan(self, start, goal):
        end = (goal[1], goal[0])
        cum, _ = self.mcp.find_costs([(start[1], start[0])], [end])
        if not np.isfinite(cum[end]):
            return None
        return np.asarray(self.mcp.traceback(end))[:, ::-1]


class Pathfinding:
    name = "pathfinding"

    def __init__(self, grid: planner.Grid):
        from pathfinding.core.diagonal_movement import DiagonalMovement
        from pathfinding.core.grid import Grid
        from pathfinding.finder.a_star import AStarFinder

        self.pg = Grid(matrix=grid.free.astype(np.int32))  # > 0 walkable
        self.finder = AStarFinder(diagonal_movement=DiagonalMovement.only_when_no_obstacle)
        self.cleanup_ms: list[float] = []

    def before(self):
        """Reset the grid's node state (the library requires it between queries); timed apart."""
        t = time.perf_counter()
        self.pg.cleanup()
        self.cleanup_ms.append((time.perf_counter() - t) * 1e3)

    def plan(self, start, goal):
        path, _ = self.finder.find_path(self.pg.node(*start), self.pg.node(*goal), self.pg)
        return np.array([(n.x, n.y) for n in path]) if path else None


class Networkx:
    name = "networkx"

    def __init__(self, grid: planner.Grid):
        import networkx as nx

        self._astar, self._nx = nx.astar_path, nx
        free = grid.free
        h, w = free.shape
        g = nx.Graph()
        ys, xs = np.nonzero(free)
        g.add_nodes_from(zip(xs.tolist(), ys.tolist()))  # nodes are (x, y)

        def edges(mask, x0, y0, dx, dy, weight):
            yy, xx = np.nonzero(mask)
            a = zip((xx + x0).tolist(), (yy + y0).tolist())
            b = zip((xx + x0 + dx).tolist(), (yy + y0 + dy).tolist())
            g.add_weighted_edges_from(zip(a, b, [weight] * len(xx)))

        edges(free[:, :-1] & free[:, 1:], 0, 0, 1, 0, 1.0)
        edges(free[:-1, :] & free[1:, :], 0, 0, 0, 1, 1.0)
        # a diagonal edge only where the 2x2 block is all free: no corner cutting, as in the .scen optimum
        block = free[:-1, :-1] & free[1:, 1:] & free[:-1, 1:] & free[1:, :-1]
        edges(block, 0, 0, 1, 1, SQRT2)
        edges(block, 1, 0, -1, 1, SQRT2)
        self.graph = g

    @staticmethod
    def _h(u, v):
        return math.hypot(u[0] - v[0], u[1] - v[1])

    def plan(self, start, goal):
        try:
            return np.array(self._astar(self.graph, tuple(start), tuple(goal), heuristic=self._h, weight="weight"))
        except self._nx.NetworkXNoPath:
            return None


PEERS = {cls.name: cls for cls in (Fusion, PyAstar2d, Skimage, Pathfinding, Networkx)}


# --- measuring -----------------------------------------------------------------------------------------------

@dataclass
class Run:
    """One method on one query."""

    method: str
    query: int
    ms: float
    ok: bool
    length: float = math.nan
    vs_opt: float = math.nan      # length / .scen optimum - 1
    vs_anya: float = math.nan     # length / any-angle optimum - 1
    bad_paths: int = 0            # 1 if the path has any collision or corner cut
    collisions: int = 0           # segments touching a blocked cell (or leaving the map)
    cuts: int = 0                 # diagonal grid moves past a blocked cell (or jumps)
    max_turn: float = math.nan
    turn_per_px: float = math.nan
    path: np.ndarray | None = field(default=None, repr=False)
    map_name: str = ""


def subset(n_queries: int, n: int) -> list[int]:
    """A fixed, evenly spaced subset of ``n`` query indices (all of them if ``n >= n_queries``)."""
    if n >= n_queries:
        return list(range(n_queries))
    return sorted({int(round(i)) for i in np.linspace(0, n_queries - 1, n)})


def measure(free: np.ndarray, method: str, index: int, points, ms: float, start, goal, optimum: float,
            anya: float, grid_cells=None) -> Run:
    """Check and score one path. ``grid_cells``: the grid path whose moves are checked for corner cuts
    (for the grid planners it is the path itself)."""
    if points is None or len(points) == 0:
        return Run(method, index, ms, False)
    p = np.asarray(points, dtype=np.float64)
    ok = bool(np.allclose(p[0], start) and np.allclose(p[-1], goal))
    cells = p if grid_cells is None else grid_cells
    hits, cuts = count_collisions(free, p), corner_cuts(free, np.asarray(cells, dtype=np.int64))
    length = planner.path_length(p)
    return Run(method, index, ms, ok, length, length / optimum - 1 if optimum > 0 else 0.0,
               length / anya - 1 if anya > 0 else 0.0, int(hits + cuts > 0), hits, cuts,
               planner.max_turn_deg(p), planner.max_turn_per_px(p), p)


def best_of(repeat: int, fn):
    best, out = math.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best * 1e3, out


def run_map(data, name: str, methods: list[str], n_fast: int, n_slow: int, repeat: int):
    """Plan the map's queries with every method; returns the runs and the per-map set-up times (ms)."""
    grid = planner.load_map(data / f"{name}.map")
    queries = load_queries(data, name)
    fast_idx = subset(len(queries), n_fast)
    # the slow methods' queries are a subset of the fast ones', so every method plans them
    slow_idx = {fast_idx[j] for j in subset(len(fast_idx), n_slow)}
    peers, setup = {}, {}
    for m in methods:
        t = time.perf_counter()
        peers[m] = PEERS[m](grid)
        setup[m] = (time.perf_counter() - t) * 1e3
    s0, g0 = queries[0][:2]
    for m in methods:  # compile / load kernels and warm caches outside the timing
        getattr(peers[m], "before", lambda: None)()
        peers[m].plan(s0, g0)
    runs: list[Run] = []
    for i in sorted(set(fast_idx) | slow_idx):
        start, goal, optimum, anya = queries[i]
        for m in methods:
            slow = m in SLOW
            if slow and i not in slow_idx:
                continue
            if not slow and i not in fast_idx:
                continue
            peer = peers[m]
            if hasattr(peer, "before"):
                peer.before()
            ms, points = best_of(1 if slow else repeat, lambda p=peer, s=start, g=goal: p.plan(s, g))
            cells = peer.last.grid_path if m == "fusion" and points is not None else None
            runs.append(measure(grid.free, m, i, points, ms, start, goal, optimum, anya, cells))
            runs[-1].map_name = name
    extra = {}
    if "pathfinding" in peers and peers["pathfinding"].cleanup_ms:
        extra["pathfinding cleanup (median ms per query)"] = float(np.median(peers["pathfinding"].cleanup_ms[1:]))
    del peers  # the networkx graph of a 1024^2 map holds a few GB
    return grid, runs, setup, sorted(slow_idx), extra


# --- tables --------------------------------------------------------------------------------------------------

def _mean_pct(runs: list[Run], key: str) -> float:
    return round(100 * float(np.mean([getattr(r, key) for r in runs])), 2) if runs else math.nan


def _median(runs: list[Run], key: str) -> float:
    return float(np.median([getattr(r, key) for r in runs])) if runs else math.nan


def summarize(runs: list[Run], methods: list[str], queries: set[int] | None = None) -> list[list[object]]:
    """One row per method over ``queries`` (all of each method's runs if None); ratios to fusion's runs on
    the same queries."""
    by = {m: [r for r in runs if r.method == m and (queries is None or r.query in queries)] for m in methods}
    ours = {(r.map_name, r.query): r for r in by.get("fusion", [])}
    rows = []
    for m in methods:
        rs = by[m]
        if not rs:
            continue
        ok = [r for r in rs if r.ok]
        ms = np.array([r.ms for r in rs])
        common = [(r, ours[r.map_name, r.query]) for r in ok if (r.map_name, r.query) in ours
                  and ours[r.map_name, r.query].ok]
        t_ratio = (np.median([r.ms for r, _ in common]) / np.median([o.ms for _, o in common])
                   if common else math.nan)
        l_ratio = float(np.mean([r.length / o.length for r, o in common])) if common else math.nan
        rows.append([m, len(rs), f"{len(ok)}/{len(rs)}", float(np.median(ms)), float(np.percentile(ms, 95)),
                     float(t_ratio), _mean_pct(ok, "vs_opt"), _mean_pct(ok, "vs_anya"), l_ratio,
                     f"{sum(r.bad_paths for r in ok)}/{len(ok)}", sum(r.collisions for r in ok),
                     sum(r.cuts for r in ok), _median(ok, "max_turn"), _median(ok, "turn_per_px")])
    return rows


def findings(sub_rows: list[list[object]], methods: list[str]) -> str:
    """Bullets read off the subset table (rows: map, method, then HEADERS[1:]), so a rerun rewrites them."""
    col = {h: i + 1 for i, h in enumerate(HEADERS)}
    by = {(r[0], r[1]): r for r in sub_rows}
    maps = list(dict.fromkeys(r[0] for r in sub_rows))
    out = []
    for m in methods:
        if m == "fusion":
            continue
        ratios = [float(by[n, m][col["time / fusion (medians)"]]) for n in maps if (n, m) in by]
        if ratios:
            per = ", ".join(f"{n} {r:.3g}x" for n, r in zip(maps, ratios))
            out.append(f"- {m}: median time / fusion per map: {per}.")
    exact = next((m for m in ("networkx", "pathfinding") if m in methods), None)
    if exact and "fusion" in methods:
        per = ", ".join(f"{n} {100 * (float(by[n, exact][col['length / fusion (mean)']]) - 1):.1f} %"
                        for n in maps if (n, exact) in by)
        out.append(f"- Length: the optimal 8-connected paths ({exact}) are longer than the fusion's final paths "
                   f"by (mean per map) {per}; the fusion is within "
                   + ", ".join(f"{n} {float(by[n, 'fusion'][col['length vs any-angle (mean %)']]):.1f} %"
                               for n in maps)
                   + " of the any-angle optimum.")
    if "fusion" in methods:
        turns = ", ".join(f"{n} {float(by[n, 'fusion'][col['max turn (median deg)']]):.0f} deg" for n in maps)
        out.append(f"- Smoothness: the fusion's sharpest turn (median per map): {turns}; the grid planners' paths "
                   "turn 45-90 deg at a cell. Where the map leaves no room for the field to round a corner "
                   "(2-wide maze corridors, 20 % random clutter) APF falls back to the straight key-node segments, "
                   "so the fusion turns as sharply as the grid there.")
    for m in methods:
        rows = [by[n, m] for n in maps if (n, m) in by]
        bad = [str(r[col["paths with collisions or corner cuts"]]) for r in rows]
        if any(not b.startswith("0/") for b in bad):
            out.append(f"- {m} cuts corners: paths with corner cuts per map {', '.join(bad)}; such paths "
                       "squeeze diagonally past blocked cells and can be shorter than the `.scen` optimum.")
    return "\n".join(out) + "\n"


HEADERS = ["method", "queries", "success", "median ms", "p95 ms", "time / fusion (medians)",
           "length vs .scen optimum (mean %)", "length vs any-angle (mean %)", "length / fusion (mean)",
           "paths with collisions or corner cuts", "colliding segments (total)", "corner cuts (total)",
           "max turn (median deg)",
           "turn per px (median deg/px)"]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sample", type=int, default=25, help="queries per map planned by every method")
    ap.add_argument("--repeat", type=int, default=3, help="runs per query of the fast methods (best is kept)")
    ap.add_argument("--maps", nargs="+", default=list(MAPS))
    ap.add_argument("--methods", nargs="+", default=list(PEERS), choices=list(PEERS))
    ap.add_argument("--quick", action="store_true", help="40 fast / 5 sampled queries per map, one run, print only")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/ alone")
    args = ap.parse_args(argv)
    data = require_data()
    n_fast, n_slow, repeat = (40, 5, 1) if args.quick else (200, args.sample, args.repeat)
    write = not (args.no_write or args.quick)
    methods = [m for m in PEERS if m in args.methods]
    missing = []
    for m in list(methods):
        try:
            PEERS[m](planner.Grid.from_free(np.ones((2, 2), bool)))
        except ImportError as exc:
            missing.append(f"{m} ({exc.name})")
            methods.remove(m)
    if missing:
        print(f"not installed, skipped: {', '.join(missing)} (pip install -e '.[bench]')", file=sys.stderr)

    all_rows, sub_rows, pooled, setups, notes = [], [], [], [], []
    example, everything = None, []
    example_map = EXAMPLE_MAP if EXAMPLE_MAP in args.maps else args.maps[0]
    t_run = time.perf_counter()
    for name in args.maps:
        t = time.perf_counter()
        grid, runs, setup, slow_idx, extra = run_map(data, name, methods, n_fast, n_slow, repeat)
        print(f"{name}: {time.perf_counter() - t:.0f} s", file=sys.stderr)
        fast = [m for m in methods if m in FAST]
        all_rows += [[name, *row] for row in summarize(runs, fast)]
        sub_rows += [[name, *row] for row in summarize(runs, methods, set(slow_idx))]
        pooled += [r for r in runs if r.query in set(slow_idx)]
        for r in runs:
            if name != example_map:
                r.path = None  # only the example map's paths are drawn
        everything += runs
        setups.append([name, *(setup.get(m, math.nan) for m in methods)])
        notes += [f"{name}: {k} {v:.1f}" for k, v in extra.items()]
        if name == example_map:
            example = (name, grid, slow_idx)
    elapsed = time.perf_counter() - t_run

    n_sub = len(pooled) // max(1, len(methods))
    command = "python -m bench.peers " + " ".join(argv if argv is not None else sys.argv[1:])
    body = "\n".join([
        "## Peers: the fusion planner vs other grid planners on the Moving AI maps", "", stamp(command.strip()),
        f"One run of {elapsed / 60:.1f} min, all methods interleaved per query. Paths: ours is the final "
        "smoothed path (any-angle, so it may be shorter than the 8-connected `.scen` optimum); the peers' are "
        "8-connected cell paths. Collisions and corner cuts by the independent checker (`bench/checker.py`): "
        "a segment touching a blocked cell, or a diagonal move between two cells of which one is blocked; a "
        "path that cuts corners can come out shorter than the `.scen` optimum, which forbids it. Ratios are to "
        "the fusion planner on the same queries. Fast methods: best of "
        f"{repeat} runs per query; pathfinding and networkx: one run.", "",
        f"### All queries, fast methods ({n_fast} per map)", "",
        table(["map", *HEADERS], all_rows),
        f"### Same subset for every method ({n_slow} evenly spaced queries per map)", "",
        table(["map", *HEADERS], sub_rows),
        "### Read-off (from the subset table)", "", findings(sub_rows, methods),
        f"### Pooled over the {len(args.maps)} maps (the subset, {n_sub} queries per method)", "",
        table(HEADERS, summarize(pooled, methods)),
        "### Per-map set-up, once, not in the times above (ms)", "",
        table(["map", *methods], setups) + ("\n" + "; ".join(notes) + ".\n" if notes else ""),
        NOTES,
    ])
    if write:
        from bench import figures

        paths = figures.peers_figures(FIGURES, everything, args.maps, methods, example)
        body += "\n" + "\n".join(f"![{p.stem}](figures/{p.name})" for p in paths) + "\n"
    print(body)
    if write:
        print(f"wrote {write_section('benchmarks.md', 'peers', body)}", file=sys.stderr)


if __name__ == "__main__":
    main()

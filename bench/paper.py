"""The paper's experiment: conventional A* vs the fusion algorithm from [25, 25] to six goals (Tables 2-4).

    python -m bench.paper [--repeat 21] [--no-write]

Runs, on examples/maps/paper.png (drawn by examples/maps/make_paper_map.py), three methods per case:

  conventional A*      planner.plan(heuristic="manhattan", search="astar", smoothing="none"), the paper's
                       baseline; its length is that of its grid path
  fusion               planner.plan with the paper's stages (euclidean heuristic, JPS search, the greedy
                       key-node reduction key_nodes="greedy", APF; preprocess="off")
  fusion, A* search    the same with search="astar": the same search algorithm as the baseline with the
                       paper's euclidean heuristic, so the time reduction is not just JPS

Each time is the median of --repeat plans, the methods interleaved round-robin so they share the machine's
noise. The distance field (needed by APF only) is computed once per map before timing, as the service does;
its cost is printed separately. Writes the tables into docs/paper-reproduction.md and one overlay picture of
all six cases into docs/figures/paper_cases.png.
"""

from __future__ import annotations

import argparse
import sys
import time

import cv2
import numpy as np

import planner
from bench._report import ROOT, stamp, table, write_section
from bench.checker import corner_cuts, count_collisions
from planner.render import render

MAP = ROOT / "examples" / "maps" / "paper.png"
FIGURE = ROOT / "docs" / "figures" / "paper_cases.png"
START = (25, 25)
GOALS = ((180, 280), (280, 340), (250, 340), (330, 250), (270, 310), (320, 170))
# the paper's algorithm: its euclidean heuristic, greedy key-node reduction and online search (the library's
# defaults use the octile heuristic, pull the key nodes taut and read per-map structures; none is in the paper)
PAPER = dict(heuristic="euclidean", key_nodes="greedy", preprocess="off")
METHODS = {
    "conventional A*": {**PAPER, "heuristic": "manhattan", "search": "astar", "smoothing": "none"},
    "fusion": dict(PAPER),
    "fusion, A* search": dict(search="astar", **PAPER),
}
# the paper's Table 4 (percent reductions of the fusion algorithm vs conventional A*), for the docs' comparison
PAPER_TIME_REDUCTION = (8, 37)
PAPER_LENGTH_REDUCTION = (1, 5.5)
CONVENTIONAL_PATH = (120, 40, 0)  # BGR dark blue, apart from render()'s colours


def length_of(method: str, result: planner.PlanResult) -> float:
    """The length each method reports: the baseline's grid path, the fusion's final (smoothed) path."""
    return result.grid_path_length if method == "conventional A*" else result.path_length


def time_cases(grid: planner.Grid, repeat: int) -> tuple[dict, dict]:
    """Median ms per (case, method), and one result per (case, method)."""
    times: dict[tuple[int, str], list[float]] = {}
    results: dict[tuple[int, str], planner.PlanResult] = {}
    for i, goal in enumerate(GOALS):
        for _ in range(repeat):
            for name, opts in METHODS.items():
                t = time.perf_counter()
                results[i, name] = planner.plan(grid, START, goal, **opts)
                times.setdefault((i, name), []).append((time.perf_counter() - t) * 1e3)
    return {k: float(np.median(v)) for k, v in times.items()}, results


def overlay(grid: planner.Grid, results: dict, scale: int = 2) -> np.ndarray:
    """All six cases side by side: render() of the fusion plan, plus the conventional A* path in dark blue."""
    tiles = []
    for i, goal in enumerate(GOALS):
        img = render(grid, results[i, "fusion"], scale=scale)
        base = results[i, "conventional A*"].grid_path
        pts = np.round((base + 0.5) * scale).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, CONVENTIONAL_PATH, 1, cv2.LINE_AA)
        cv2.putText(img, f"case {i + 1}: goal {list(goal)}", (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8,
                    (0, 0, 0), 2, cv2.LINE_AA)
        tiles.append(cv2.copyMakeBorder(img, 4, 4, 4, 4, cv2.BORDER_CONSTANT, value=(255, 255, 255)))
    rows = [np.hstack(tiles[j:j + 3]) for j in (0, 3)]
    legend = np.full((40, rows[0].shape[1], 3), 255, np.uint8)
    x = 10
    for label, colour in (("conventional A* (Manhattan)", CONVENTIONAL_PATH), ("fusion grid path", (230, 160, 60)),
                          ("key nodes", (40, 120, 240)), ("smoothed (APF) path", (60, 170, 20)),
                          ("start", (200, 60, 200)), ("goal", (30, 30, 220))):
        cv2.line(legend, (x, 20), (x + 40, 20), colour, 4, cv2.LINE_AA)
        cv2.putText(legend, label, (x + 48, 27), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 1, cv2.LINE_AA)
        x += 60 + 14 * len(label)
    return np.vstack([legend, *rows])


def reduction(base: float, new: float) -> float:
    return 100.0 * (base - new) / base


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=21, help="plans per case and method; the median is reported")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/ alone")
    args = ap.parse_args(argv)
    if not MAP.exists():
        sys.exit(f"{MAP} is missing: run python examples/maps/make_paper_map.py")
    grid = planner.load_map(MAP)
    t = time.perf_counter()
    grid.distance_field()
    field_ms = (time.perf_counter() - t) * 1e3
    for opts in METHODS.values():  # compile / load the kernels outside the timing
        planner.plan(grid, START, GOALS[0], **opts)
    med, results = time_cases(grid, args.repeat)

    cases, times, lengths, reductions, effort = [], [], [], [], []
    names = list(METHODS)
    for i, goal in enumerate(GOALS):
        r = {n: results[i, n] for n in names}
        ln = {n: length_of(n, r[n]) for n in names}
        for n in names:  # every reported path is checked by the independent checker
            bad = corner_cuts(grid.free, r[n].grid_path) + count_collisions(grid.free, r[n].waypoints)
            if bad:
                sys.exit(f"case {i + 1}, {n}: {bad} collisions or corner cuts")
        cases.append([i + 1, list(START), list(goal)])
        times.append([i + 1, *(med[i, n] for n in names)])
        lengths.append([i + 1, ln["conventional A*"], r["fusion"].grid_path_length, r["fusion"].key_path_length,
                        ln["fusion"], ln["fusion, A* search"]])
        reductions.append([i + 1, reduction(med[i, names[0]], med[i, "fusion"]),
                           reduction(med[i, names[0]], med[i, "fusion, A* search"]),
                           reduction(ln[names[0]], ln["fusion"]), reduction(ln[names[0]], ln["fusion, A* search"])])
        effort.append([i + 1, *(r[n].expansions for n in names), *(r[n].timings["astar"] for n in names),
                       r["fusion"].timings["keynodes"] + r["fusion"].timings["smoothing"],
                       r["fusion"].max_turn_deg, r["conventional A*"].max_turn_deg])
    mean = lambda rows, j: float(np.mean([row[j] for row in rows]))  # noqa: E731
    times.append(["mean", *(mean(times, j) for j in (1, 2, 3))])
    lengths.append(["mean", *(mean(lengths, j) for j in (1, 2, 3, 4, 5))])
    reductions.append(["mean", *(mean(reductions, j) for j in (1, 2, 3, 4))])

    command = "python -m bench.paper " + " ".join(argv if argv is not None else sys.argv[1:])
    body = "\n".join([
        "## Measured tables", "", stamp(command.strip()),
        f"Map `examples/maps/paper.png` ({grid.width}x{grid.height}, {100 * grid.free_fraction:.0f} % free). "
        f"Each time is the median of {args.repeat} plans, the three methods interleaved; the distance field "
        f"(used by APF) was computed once before timing: {field_ms:.2f} ms. Every path passed the independent "
        "checker (`bench/checker.py`: no collisions, no corner cuts).", "",
        "### Table 1 analogue: the cases", "", table(["case", "start [x, y]", "goal [x, y]"], cases),
        "### Table 2 analogue: running time (ms, median)", "",
        table(["case", "conventional A* (Manhattan)", "fusion (JPS)", "fusion, A* search"], times),
        "### Table 3 analogue: path length (pixels)", "",
        "Conventional A*: its 8-connected grid path. Fusion: the optimal grid path (euclidean heuristic), its "
        "key-node path, and the final smoothed path, which is the length the fusion reports.", "",
        table(["case", "conventional A*", "fusion grid path", "fusion key-node path", "fusion final",
               "fusion, A* search, final"], lengths),
        "### Table 4 analogue: reductions vs conventional A* (%)", "",
        f"The paper: {PAPER_TIME_REDUCTION[0]}-{PAPER_TIME_REDUCTION[1]} % less time, "
        f"{PAPER_LENGTH_REDUCTION[0]}-{PAPER_LENGTH_REDUCTION[1]} % shorter paths. Negative = the fusion is slower.",
        "", table(["case", "time, fusion", "time, fusion A* search", "length, fusion", "length, fusion A* search"],
                  reductions),
        "### Why: search effort (one plan each)", "",
        "Expansions: cells popped (A*) or jump points (JPS). Search ms: the search stage alone; "
        "post-processing: key nodes + APF of the fusion; max turn: sharpest heading change of the final path.", "",
        table(["case", "expansions A* Manhattan", "expansions fusion JPS", "expansions fusion A*",
               "search ms A* Manhattan", "search ms JPS", "search ms fusion A*", "post-processing ms (fusion)",
               "max turn fusion (deg)", "max turn A* (deg)"], effort),
    ])
    print(body)
    if not args.no_write:
        FIGURE.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(FIGURE), overlay(grid, results), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(f"wrote {FIGURE}", file=sys.stderr)
        print(f"wrote {write_section('paper-reproduction.md', 'paper-tables', body)}", file=sys.stderr)


if __name__ == "__main__":
    main()

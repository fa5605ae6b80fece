"""Planner benchmark on the shared Moving AI maps: the full fusion plan vs pyastar2d, in one run.

    python -m bench.planner [--repeat 3] [--maps AR0500SR Milan_1_1024]

For every query of every map (all 200) it times planner.plan with default options and pyastar2d on the
same query, interleaved so both see the same machine noise (each time is the best of --repeat runs),
checks every path with the independent checker, and writes the tables to docs/benchmarks.md. Per map it also
builds what the service would (a JPS+ table, kept where it pays; where not, a subgoal graph kept where its
probe says it pays) and, for the tables' "kept or not" columns, a table and a graph kept whatever they give,
so their build time, memory and query times with and without them are shown on every map. Where both are
declined (random clutter) the service builds a uniform landmark table (online JPS's differential heuristic,
kept where its probe pays), so the default plan reads it there; a table kept whatever is built on every map
for its table too, and a 1024x1024 clutter map (random512 tiled 2x2) shows the build against issue 15's
5 s / 64 MB.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time

import numpy as np

import planner
from bench._report import MAPS, best_of, require_data, stamp, table, write_section
from bench._visibility import any_angle_optimum, wrap_points
from bench.checker import corner_cuts, count_collisions
from planner import _kernels as k
from planner import jps_plus, landmarks, subgoals
from planner.search import _workspace

try:
    import pyastar2d
except ImportError:  # the peer is optional: pip install -e '.[bench]'
    pyastar2d = None


#: the exact reference tries every wrap point from every node it expands: maps with more are left out
EXACT_MAX_CORNERS = 10_000


def load_queries(data, name):
    scen = [ln.split("\t") for ln in (data / f"{name}.map.scen").read_text().splitlines()[1:] if ln.strip()]
    with open(data / f"{name}.anyangle.csv") as fh:
        anya = [float(r["anya_optimal_anyangle"]) for r in csv.DictReader(fh)]
    return [((int(f[4]), int(f[5])), (int(f[6]), int(f[7])), float(f[8]), a) for f, a in zip(scen, anya)]


def read_answer(prepared, start, goal):
    """The floor: trace the search's parents into the grid path and take its length (the search already
    ran: its parents are in this thread's workspace)."""
    ws = _workspace(prepared.passable.size)
    path = k.trace_path(ws.parent, prepared.node(goal), prepared.passable.shape[1])
    return planner.path_length(path)


def run_map(data, name, repeat, exact_queries):
    grid = planner.load_map(data / f"{name}.map")
    t = time.perf_counter()
    grid.distance_field()
    field_ms = (time.perf_counter() - t) * 1e3
    weights = np.where(grid.free, 1.0, np.inf).astype(np.float32)
    queries = load_queries(data, name)
    small = planner.load_map(np.ones((8, 8), dtype=bool))
    planner.plan(small, (0, 0), (7, 5), preprocess="build")  # compile / load the JPS+ kernels
    planner.plan(grid, queries[0][0], queries[0][1])  # and the others, outside the timing
    prepared = grid.prepare()
    # the service's policy (service/preprocess.py): build the JPS+ table, keep it only where it pays
    forced = planner.load_map(data / f"{name}.map").prepare()  # a table kept whether it pays or not
    build_s = forced.build_jump_table(keep="always")
    table = forced.jump_table
    pre = dict(build_ms=build_s * 1e3, mb=table.nbytes / 2**20, scan=jps_plus.mean_scan(table, forced.passable))
    prepared.build_jump_table(keep="if_worth")
    if prepared.jump_table_state == "declined":  # then the service builds the subgoal graph, kept if it pays
        prepared.build_subgoal_graph(keep="if_worth")
        if prepared.subgoal_graph_state == "declined":  # and then the uniform landmark table, kept if it pays
            prepared.build_uniform_landmarks(keep="if_worth")
    pre["state"] = prepared.jump_table_state
    pre["graph_state"] = prepared.subgoal_graph_state if prepared.jump_table_state == "declined" else "not built"
    pre["marks_state"] = prepared.landmark_table_state if pre["graph_state"] == "declined" else "not built"
    pre["probe"] = prepared.subgoal_probe_ms
    pre["marks_probe"] = prepared.landmark_probe_ms
    # a uniform landmark table kept whether it pays or not (online JPS reads it: no table, no graph here)
    with_marks = planner.load_map(data / f"{name}.map").prepare()
    with_marks.components()  # the region labels are the map's, not the table's
    marks_s = with_marks.build_uniform_landmarks()
    marks = with_marks.landmark_table
    pre.update(marks_ms=marks_s * 1e3, marks_mb=marks.nbytes / 2**20, marks_count=marks.nodes.size)
    with_marks.plan(queries[0][0], queries[0][1])
    # a subgoal graph kept whether it pays or not (its contraction hierarchy included)
    with_graph = planner.load_map(data / f"{name}.map").prepare()
    graph_s = with_graph.build_subgoal_graph(keep="always")
    graph = with_graph.subgoal_graph
    pre.update(graph_ms=graph_s * 1e3, graph_mb=graph.nbytes / 2**20 if graph else float("nan"),
               forced="built" if graph else "declined (scans too long, or mostly uncontracted)",
               subgoals=graph.subgoals if graph else "", core=graph.core if graph else "")
    if graph is not None:
        with_graph.plan(queries[0][0], queries[0][1])
    # the exact any-angle optimum under our own sight rule (bench/_visibility.py), where the map is small enough
    corners = wrap_points(prepared.passable)
    exact_n = exact_queries if len(corners) <= EXACT_MAX_CORNERS else 0
    rows = []
    for start, goal, optimum, anya in queries:
        ours_ms, r = best_of(repeat, lambda s=start, g=goal: planner.plan(grid, s, g))
        online_ms, online = best_of(repeat, lambda s=start, g=goal: planner.plan(grid, s, g, preprocess="off"))
        table_ms = best_of(repeat, lambda s=start, g=goal: forced.plan(s, g))[0]
        graph_search_ms = graph_plan_ms = float("nan")
        if graph is not None:
            graph_search_ms, gr = best_of(repeat, lambda s=start, g=goal: planner.astar(with_graph, s, g))
            assert gr.method == "subgoals" and abs(planner.path_length(gr.path) - optimum) < 1e-6, (name, start, goal)
            graph_plan_ms = best_of(repeat, lambda s=start, g=goal: with_graph.plan(s, g))[0]
        marks_search_ms, mr = best_of(repeat, lambda s=start, g=goal: planner.astar(with_marks, s, g))
        assert mr.method == "jps_landmarks" and abs(planner.path_length(mr.path) - optimum) < 1e-6, (name, start, goal)
        marks_plan_ms = best_of(repeat, lambda s=start, g=goal: with_marks.plan(s, g))[0]
        online_exp = planner.astar(prepared, start, goal, use_table=False).expansions
        floor_ms, _ = best_of(repeat, lambda s=start, g=goal: read_answer(prepared, s, g))
        greedy = planner.key_nodes(prepared, r.grid_path, optimal=True, method="greedy")
        refined_ms, refined = best_of(repeat, lambda p=r.grid_path: planner.key_nodes(prepared, p, optimal=True,
                                                                                     method="refined"))
        taut_ms, _ = best_of(repeat, lambda p=r.grid_path: planner.key_nodes(prepared, p, optimal=True, method="taut"))
        exact = any_angle_optimum(prepared.passable, corners, start, goal) if len(rows) < exact_n else float("nan")
        peer_ms, peer_len, peer_cuts = float("nan"), float("nan"), 0
        if pyastar2d is not None:
            peer_ms, path = best_of(repeat, lambda s=start, g=goal: pyastar2d.astar_path(
                weights, (s[1], s[0]), (g[1], g[0]), allow_diagonal=True))
            cells = path[:, ::-1]  # (row, col) -> [x, y]
            peer_len, peer_cuts = planner.path_length(cells), corner_cuts(grid.free, cells)
        key_turn = planner.max_turn_per_px(r.key_nodes)
        rows.append(dict(
            ours=ours_ms, peer=peer_ms, online=online_ms, online_search=online.timings["astar"], floor=floor_ms,
            greedy_vs_anya=planner.path_length(greedy) / anya - 1, with_table=table_ms,
            refined_vs_anya=planner.path_length(refined) / anya - 1, exact_vs_anya=exact / anya - 1,
            key_vs_exact=r.key_path_length / exact - 1, refined_ms=refined_ms, taut_ms=taut_ms,
            jps_plus=r.search_used == "jps+", subgoals=r.search_used == "subgoals", graph_search=graph_search_ms,
            graph_plan=graph_plan_ms, marks_search=marks_search_ms, marks_plan=marks_plan_ms,
            marks_expansions=mr.expansions, online_expansions=online_exp, landmarks=r.search_used == "jps_landmarks",
            rest=ours_ms - r.timings["astar"] - r.timings["keynodes"] - r.timings["smoothing"],
            astar=r.timings["astar"], keynodes=r.timings["keynodes"],
            smoothing=r.timings["smoothing"], expansions=r.expansions, optimal=abs(r.grid_path_length - optimum) < 1e-6,
            key_vs_anya=r.key_path_length / anya - 1, final_vs_anya=r.path_length / anya - 1,
            final_longer=r.path_length > r.grid_path_length + 1e-9, turn=r.max_turn_per_px, key_turn=key_turn,
            turn_ratio=r.max_turn_per_px / key_turn if key_turn > 0 else np.nan, max_turn=r.max_turn_deg,
            fallbacks=r.apf_fallbacks, legs=len(r.key_nodes) - 1,
            collisions=count_collisions(grid.free, r.waypoints) + count_collisions(grid.free, r.key_nodes)
            + corner_cuts(grid.free, r.grid_path),
            peer_vs_opt=peer_len / optimum - 1 if optimum > 0 else 0.0, peer_cuts=peer_cuts))
    return grid, field_ms, rows, pre


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--maps", nargs="+", default=list(MAPS))
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    ap.add_argument("--exact", type=int, default=20, metavar="N",
                    help="the exact any-angle optimum under our sight rule for the first N queries of the maps "
                         f"with at most {EXACT_MAX_CORNERS} wrap points (AR0500SR, Milan: 0.1-1 s a query)")
    args = ap.parse_args(argv)
    data = require_data()
    if pyastar2d is None:
        print("pyastar2d is not installed (pip install -e '.[bench]'): its columns are empty", file=sys.stderr)
    speed, stages, quality, prep, floor, graphs, marks, targets = [], [], [], [], [], [], [], []
    load = os.getloadavg()
    for name in args.maps:
        grid, field_ms, rows, pre = run_map(data, name, args.repeat, args.exact)
        col = {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}
        med = {k: float(np.nanmedian(v)) if np.isfinite(v).any() else float("nan") for k, v in col.items()}
        speed.append([name, f"{grid.width}x{grid.height}", len(rows), med["ours"],
                      float(np.percentile(col["ours"], 95)), med["peer"],
                      float(np.percentile(col["peer"], 95)) if pyastar2d else float("nan"),
                      med["ours"] / med["peer"], float(np.percentile(col["ours"], 95) / np.percentile(col["peer"], 95)),
                      field_ms])
        stages.append([name, med["astar"], med["keynodes"], med["smoothing"], med["rest"], int(med["expansions"]),
                       int(col["expansions"].max())])
        prep.append([name, pre["state"], pre["build_ms"], pre["mb"], pre["scan"], med["online_search"],
                     med["online"], med["with_table"], f"{int(col['jps_plus'].sum())}/{len(rows)}"])
        online_probe, graph_probe = pre["probe"]
        graphs.append([name, pre["graph_state"], pre["forced"], pre["graph_ms"], pre["graph_mb"], pre["subgoals"],
                       pre["core"],
                       graph_probe / online_probe if online_probe > 0 else float("nan"), med["online_search"],
                       med["graph_search"], float(np.percentile(col["graph_search"], 95)), med["online"],
                       med["graph_plan"], f"{int(col['subgoals'].sum())}/{len(rows)}"])
        online_probe, marks_probe = pre["marks_probe"]
        marks.append([name, pre["marks_state"], pre["marks_ms"], pre["marks_mb"], pre["marks_count"],
                      marks_probe / online_probe if online_probe > 0 else float("nan"), med["online_expansions"],
                      med["marks_expansions"], med["online_search"], float(np.percentile(col["online_search"], 95)),
                      med["marks_search"], float(np.percentile(col["marks_search"], 95)), med["online"],
                      med["marks_plan"], f"{int(col['landmarks'].sum())}/{len(rows)}"])
        targets.append(_verdict(name, med["ours"] / med["peer"], float(np.percentile(col["ours"], 95)
                                                                         / np.percentile(col["peer"], 95)),
                                f"{int(col['optimal'].sum())}/{len(rows)}"))
        f = med["floor"]
        floor.append([name, f, med["astar"] / f, med["keynodes"] / f, med["smoothing"] / f, med["ours"] / f])
        quality.append([
            name, f"{int(col['optimal'].sum())}/{len(rows)}", 100 * float(col["greedy_vs_anya"].mean()),
            100 * float(col["refined_vs_anya"].mean()), 100 * float(col["key_vs_anya"].mean()),
            _mean_pct(col["exact_vs_anya"]), _mean_pct(col["key_vs_exact"]), med["refined_ms"], med["taut_ms"],
            100 * float(col["final_vs_anya"].mean()), int(col["final_longer"].sum()), med["key_turn"], med["turn"],
            med["turn_ratio"], med["max_turn"], f"{int(col['fallbacks'].sum())}/{int(col['legs'].sum())}",
            int(col["collisions"].sum()), 100 * float(col["peer_vs_opt"].mean()), int(col["peer_cuts"].sum())])
        print(f"{name}: done", file=sys.stderr)
    command = "python -m bench.planner " + " ".join(argv if argv is not None else sys.argv[1:])
    body = "\n".join([
        "## Planner: the fusion plan vs pyastar2d on the Moving AI maps", "", stamp(command.strip()),
        "Every query of every map (200 each); each time is the best of "
        f"{args.repeat} runs, fusion and pyastar2d interleaved per query; the distance field is computed once "
        "per map before timing (its cost is the last column) and reused, as the service does.", "",
        f"Load average at the start: {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f} (2 cores, shared).", "",
        "### Time per plan (ms)", "",
        table(["map", "size", "queries", "fusion median", "fusion p95", "pyastar2d median", "pyastar2d p95",
               "ratio fusion/pyastar2d (medians)", "ratio (p95s)", "distance field, once"], speed),
        "### Per-map preprocessing (JPS+ jump tables, `planner.jps_plus`)", "",
        "Built once per map as the service does (`service/preprocess.py`: in a worker thread after two plans, kept "
        f"only where the mean straight scan is at least {jps_plus.MIN_MEAN_SCAN} cells); memory is the table "
        "(16 bytes a padded cell, counted in the prepared map's `nbytes`). Times: medians, ms.", "",
        table(["map", "table", "build ms", "table MB", "mean scan (cells)", "search, online JPS",
               "plan, online JPS", "plan, with a table (kept or not)", "plans served by JPS+ (default)"], prep),
        "### Per-map preprocessing (subgoal graphs with a contraction hierarchy, `planner.subgoals`)", "",
        "Where the JPS+ table is declined the service builds the map's subgoal graph and its contraction "
        "hierarchy in the same background job and keeps it only when a probe of "
        f"{subgoals.PROBE_QUERIES} random queries on the map runs in at most {subgoals.KEEP_RATIO} of online "
        "JPS's time (probe ratio column); the build's work is bounded "
        f"({subgoals.CONTRACTION_WORK_PER_CELL} units a padded cell), past which the nodes left stay an "
        "uncontracted core that queries search both ways; a build is declined when its scans pass "
        f"{subgoals.SCAN_CELLS_PER_CELL} cells a padded cell (open maps) or its core passes "
        f"{subgoals.MAX_CORE_SHARE:.0%} of the subgoals (random clutter). Here every map also gets a graph kept "
        "whatever the probe says, to show what it would cost and give (memory: counted in the prepared map's "
        "`nbytes`). "
        "Times: medians (p95 where said), ms; every graph path is checked against the `.scen` optimum.", "",
        table(["map", "graph (default)", "graph, kept or not", "build ms (with hierarchy)", "graph MB", "subgoals",
               "core left",
               "probe: graph / online", "search, online JPS", "search, with the graph", "search with the graph, p95",
               "plan, online JPS", "plan, with the graph", "plans served by the graph (default)"], graphs),
        "### Per-map preprocessing (uniform landmark tables, `planner.landmarks`)", "",
        "Where the JPS+ table and the subgoal graph are both declined the service builds a uniform landmark "
        "table in the same background job (`PreparedMap.build_uniform_landmarks`: the grid distance from "
        f"{landmarks.UNIFORM_LANDMARKS} landmarks spread along the border, fewer on large maps, at most "
        f"{landmarks.UNIFORM_BUILD_CELLS:,} cells settled in all; uint16 sixteenths, 2 bytes a padded cell and "
        "landmark, counted in the prepared map's `nbytes`) and keeps it when the same probe runs in at most "
        f"{landmarks.UNIFORM_KEEP_RATIO} of online JPS's time with it; online JPS then adds the differential "
        f"heuristic max |d(L, goal) - d(L, n)| over the {landmarks.UNIFORM_ACTIVE} landmarks best at the start. "
        "Here every map also gets a table kept whatever (its build and memory, and its queries: online JPS "
        "reading it; every path checked against the `.scen` optimum). Expansions: jump points, medians. "
        "Times: medians (p95 where said), ms.", "",
        table(["map", "table (default)", "build ms", "table MB", "landmarks", "probe: with / online",
               "expansions, online JPS", "expansions, with the table", "search, online JPS", "search, online p95",
               "search, with the table", "search with the table, p95", "plan, online JPS", "plan, with the table",
               "plans served by the table (default)"], marks),
        _tiled_build(data, args.maps), "",
        "### Targets (issue 15.1)", "",
        "Full plan (default options, the service's preprocessing) over pyastar2d in this run; the grid path "
        "equal to the `.scen` optimum on every query.", "",
        table(["map", "median ratio", "median target", "p95 ratio (target <= 1)", "grid = optimum", "verdict"],
              targets),
        "### The floor: reading the answer alone", "",
        "Floor: trace the search's parents into the grid path and compute its length (`read_answer`), the least "
        "any query must do; then each stage's median over the floor's median.", "",
        table(["map", "floor ms", "search / floor", "key nodes / floor", "smoothing / floor", "plan / floor"],
              floor),
        "### Stages (median ms) and search effort", "",
        "Rest: the plan's time minus its three stages (options, endpoint checks, the answer's metrics: lengths, "
        "turns, clearance, cost, headings).", "",
        table(["map", "search", "key nodes", "smoothing", "rest", "median expansions (jump points or subgoals)",
               "max expansions"], stages),
        "### Path quality", "",
        "Lengths vs the `.scen` optimum (8-connected) and the Anya any-angle optimum of `.anyangle.csv` (start "
        "and goal at cell corners there, at cell centres here: the same coordinates, half a cell apart relative "
        "to the obstacles, so a reference, not a bound). *Exact*: the any-angle optimum under our own sight "
        f"rule, start and goal at cell centres (`bench/_visibility.py`), for the first {args.exact} queries of the "
        f"maps with at most {EXACT_MAX_CORNERS} wrap points (empty: not computed); *taut vs exact* compares "
        "the same queries. Key nodes: greedy (the paper's), refined (cells moved along the grid path), taut "
        "(the default: pulled taut around the corners), each timed alone on the plan's grid path (best of the runs). "
        "Turn per px: the largest heading change over any pixel of travel "
        "(`planner.max_turn_per_px`); ratio: median over queries of smoothed / key-node. Collisions: grid "
        "corner cuts plus key-node and final segments touching a blocked cell, by the independent checker "
        "(`bench/checker.py`).", "",
        table(["map", "grid = optimum", "greedy key vs any-angle (mean %)", "refined key vs any-angle (mean %)",
               "taut key (default) vs any-angle (mean %)", "exact vs any-angle (mean %)", "taut key vs exact (mean %)",
               "refined key nodes ms (median)", "taut key nodes ms (median)",
               "final vs any-angle (mean %)",
               "final longer than grid", "key turn/px (median deg)", "final turn/px (median deg)",
               "turn/px ratio (median)", "final max turn (median deg)", "APF fallbacks / legs", "collisions",
               "pyastar2d vs optimum (mean %)", "pyastar2d corner cuts"], quality),
    ])
    print(body)
    if not args.no_write:
        print(f"wrote {write_section('benchmarks.md', 'planner', body)}", file=sys.stderr)


#: issue 15's full-plan median targets (fusion / pyastar2d); the p95 target is 1.0 on every map
MEDIAN_TARGETS = {"AR0500SR": 0.5, "maze512-2-5": 0.5, "random512-20-0": 1.0, "Milan_1_1024": 0.5}


def _verdict(name, median_ratio, p95_ratio, optimal):
    target = MEDIAN_TARGETS.get(name, float("nan"))
    met = median_ratio <= target and p95_ratio <= 1.0 and optimal.split("/")[0] == optimal.split("/")[1]
    return [name, median_ratio, target, p95_ratio, optimal, "met" if met else "missed"]


def _tiled_build(data, names):
    """The whole background job on a 1024x1024 clutter map (random512 tiled 2x2), in the order the service's
    preprocessor runs it (service/preprocess.py: the JPS+ table, then the subgoal graph, then the uniform
    landmark table, each kept only if it pays), against issue 15's bound."""
    if "random512-20-0" not in names:
        return ""
    free = np.tile(planner.load_map(data / "random512-20-0.map").free, (2, 2))
    prepared = planner.load_map(free).prepare()
    prepared.components()
    t = time.perf_counter()
    table_s = prepared.build_jump_table(keep="if_worth")
    graph_s = prepared.build_subgoal_graph(keep="if_worth")
    marks_s = prepared.build_uniform_landmarks(keep="if_worth")
    job_s = time.perf_counter() - t
    table = prepared.landmark_table
    return (f"A 1024x1024 clutter map (random512 tiled 2x2), the background job as the service runs it: "
            f"JPS+ table {prepared.jump_table_state} in {table_s:.2f} s, subgoal graph "
            f"{prepared.subgoal_graph_state} in {graph_s:.2f} s, landmark table {prepared.landmark_table_state} "
            f"({table.nodes.size} landmarks, {table.nbytes / 2**20:.1f} MB) in {marks_s:.2f} s with its probe: "
            f"{job_s:.2f} s in all (issue 15: at most 5 s and 64 MB).")


def _mean_pct(values):
    values = values[np.isfinite(values)]
    return f"{100 * float(values.mean()):.3g} ({len(values)})" if len(values) else ""


if __name__ == "__main__":
    main()

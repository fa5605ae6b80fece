"""Live-map patch benchmark: a 10x10 patch on Milan_1_1024, incremental update vs full recomputation.

    python -m bench.patches [--patches 20] [--repeat 3] [--no-write]

The parent grid has its distance field and three prepared maps cached (binary; robot_radius 2 px; and a
costmap: robot_radius 2 px, inflation_radius 6 px, cost_scaling_factor 0.5 /px), as a service's cached map
has after some plans. For each of ``--patches`` 10x10 patches at random places (fixed seed): ``block`` on
cells that are all free, and ``free`` on 10x10 windows that hold obstacles:

- incremental: :func:`planner.patch_grid` (new free mask and id, field and the three prepared maps derived
  from the parent's inside the window);
- full: the same new grid built from its cells and prepared from scratch (``Grid.from_free`` + the field +
  the three prepared maps).

Both give the same arrays (checked for every patch). Times are the best of ``--repeat``; the field alone
(:func:`planner.patches.derive_field`: window search and windowed update, vs the whole map's transform) is
shown too. Region labels
(components) are lazy in both and not timed. Writes the table to docs/benchmarks.md (section "patches").
"""

from __future__ import annotations

import argparse
import sys
from functools import partial

import numpy as np

import planner
from bench._report import best_of, require_data, stamp, table, write_section
from planner.costmap import padded_distance_field
from planner.patches import derive_field

MAP = "Milan_1_1024"
SIZE = 10
SEED = 13
PREPARED = (dict(), dict(robot_radius=2.0), dict(robot_radius=2.0, inflation_radius=6.0, cost_scaling_factor=0.5))


def parent_grid(free: np.ndarray) -> planner.Grid:
    grid = planner.Grid.from_free(free)
    for params in PREPARED:
        grid.prepare(**params)
    return grid


def full_rebuild(free: np.ndarray) -> planner.Grid:
    grid = planner.Grid.from_free(free)
    for params in PREPARED:
        grid.prepare(**params)
    return grid


def patch_places(free: np.ndarray, op: str, count: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    h, w = free.shape
    places = []
    while len(places) < count:
        x, y = (int(v) for v in rng.integers(0, [w - SIZE, h - SIZE]))
        block = free[y:y + SIZE, x:x + SIZE]
        if (op == "block" and block.all()) or (op == "free" and not block.all()):
            places.append((x, y))
    return places


def same(a: planner.Grid, b: planner.Grid) -> bool:
    if a.map_id != b.map_id or not np.array_equal(a._field(), b._field()):
        return False
    for p in a.cached_prepared():
        q = b.prepared(p.params)
        if not np.array_equal(p.passable, q.passable) or p.costed != q.costed:
            return False
        if (p.costs is None) != (q.costs is None) or (p.costs is not None and not np.array_equal(p.costs, q.costs)):
            return False
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--patches", type=int, default=20, help="patches per op")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    data = require_data()
    base = planner.load_map(data / f"{MAP}.map")
    parent = parent_grid(base.free)
    rng = np.random.default_rng(SEED)
    rows, ratios = [], []
    for op in ("block", "free"):
        inc_ms, full_ms, field_inc, field_full, areas = [], [], [], [], []
        for x, y in patch_places(base.free, op, args.patches, rng):
            patch = [{"op": op, "rect": [x, y, x + SIZE - 1, y + SIZE - 1]}]
            t_inc, result = best_of(args.repeat, partial(planner.patch_grid, parent, patch))
            child_free = result.grid.free
            t_full, rebuilt = best_of(args.repeat, partial(full_rebuild, child_free))
            if not same(result.grid, rebuilt):
                print(f"MISMATCH at {op} {x},{y}", file=sys.stderr)
                return 1
            old = parent._field()
            ys, xs = np.nonzero(child_free != parent.free)
            t_fi, _ = best_of(args.repeat, partial(derive_field, old, child_free, ys, xs))
            t_ff, _ = best_of(args.repeat, partial(padded_distance_field, child_free))
            y0, y1, x0, x1 = result.field_window
            inc_ms.append(t_inc)
            full_ms.append(t_full)
            field_inc.append(t_fi)
            field_full.append(t_ff)
            areas.append((y1 - y0 + 1) * (x1 - x0 + 1))
        med = {k: float(np.median(v)) for k, v in
               dict(inc=inc_ms, full=full_ms, fi=field_inc, ff=field_full, area=areas).items()}
        ratios.append(med["full"] / med["inc"])
        rows.append([op, len(inc_ms), med["area"], float(np.max(areas)), med["inc"], float(np.percentile(inc_ms, 95)),
                     med["full"], med["full"] / med["inc"], float(np.min(np.array(full_ms) / np.array(inc_ms))),
                     med["fi"], med["ff"], med["ff"] / med["fi"]])
    headers = ["op", "patches", "median window cells", "largest window cells", "incremental median ms",
               "incremental p95 ms", "full median ms", "speed-up (medians)", "smallest speed-up",
               "field only: windowed ms", "field only: whole map ms", "field speed-up"]
    text = table(headers, rows)
    print(text)
    load = open("/proc/loadavg").read().split()[:3]
    body = (f"## Live-map patches: a {SIZE}x{SIZE} patch on {MAP}, incremental vs full recomputation\n\n"
            + stamp(f"python -m bench.patches --patches {args.patches} --repeat {args.repeat}") + "\n"
            "The machine is shared (2 cores, up to five jobs at once): times are noisy, compare within a table "
            f"(load average at the end of this run: {' '.join(load)}; a busier machine slows the full "
            "recomputation, which is memory-bound, more than the update).\n\n"
            f"The parent (1024x1024) has its distance field and three prepared maps cached (binary; robot_radius "
            f"2 px; robot_radius 2 px with inflation_radius 6 px, cost_scaling_factor 0.5 /px). Per op, "
            f"{args.patches} {SIZE}x{SIZE} patches at random places (seed {SEED}): `block` on all-free cells, "
            f"`free` on windows holding obstacles. *Incremental*: `planner.patch_grid` (new cells, id, field and "
            f"the three prepared maps derived inside the window, see `planner.patches`). *Full*: the same child "
            f"built from its cells and prepared from scratch. Both give identical arrays (checked for every "
            f"patch). Times are the best of {args.repeat}; *window cells* is the recomputed field window "
            f"(the map has 1,052,676 padded cells). Target of issue 13: at least 10x cheaper.\n\n" + text
            + "\nWhere the time goes (best of 5, median over the block patches, an earlier run): parsing 0.10 ms, "
            "the new cells 0.15, the new id (hash) 0.25, the window search 0.31, the field 0.83 (of which 0.29 "
            "copying the parent's 4 MB field), masks and costs of the three prepared maps 0.67: the child owns "
            "new arrays, so copying them is a floor of about 1 ms whatever the patch. A `block` patch in Milan's "
            "open squares changes distances up to 150 cells away, hence its larger windows: the patches with the "
            "largest "
            "windows are the ones below 10x (*smallest speed-up*). The ratio moves with the machine's load: runs "
            "of this benchmark during development gave 7.7x (block, load 3.4) to 16.5x (block, load 8.4) on the "
            "medians.\n")
    if not args.no_write:
        path = write_section("benchmarks.md", "patches", body)
        print(f"wrote {path}")
    return 0 if min(ratios) >= 10 else 2


if __name__ == "__main__":
    sys.exit(main())

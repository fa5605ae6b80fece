"""``fusion-planner plan``: plan once on a map file and print times and lengths, like the paper."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import PlannerError
from .io import load_map
from .options import FRAMES, HEURISTICS, SEARCHES, SMOOTHINGS
from .planning import plan


def parse_point(text: str) -> tuple[float, float]:
    """``X,Y``: cells, or metres with ``--frame world`` (the planner checks which)."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y numbers, got {text!r}") from None
    return x, y


def add_plan_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", type=Path, help="PNG/JPEG/BMP/PGM image (dark = obstacle), Moving AI .map file, "
                   "or ROS map_server .yaml")
    p.add_argument("--start", type=parse_point, required=True, metavar="X,Y")
    p.add_argument("--goal", type=parse_point, required=True, metavar="X,Y")
    p.add_argument("--heuristic", choices=HEURISTICS, default="euclidean")
    p.add_argument("--search", choices=SEARCHES, default="jps")
    p.add_argument("--smoothing", choices=SMOOTHINGS, default="apf")
    p.add_argument("--robot-radius", type=float, default=0.0, metavar="R", help="pixels (metres with --frame "
                   "world)")
    p.add_argument("--frame", choices=FRAMES, default="pixel", help="world: points and lengths in metres "
                   "(maps with a resolution)")
    p.add_argument("--goal-tolerance", type=float, default=0.0, metavar="D",
                   help="plan to the nearest reachable cell within D of a blocked or unreachable goal")
    p.add_argument("--inflation-radius", type=float, default=0.0, metavar="D", help="costmap: cells within D "
                   "of an obstacle cost 252 * exp(-cost_scaling_factor * (d - robot_radius)); 0: no inflation")
    p.add_argument("--cost-scaling-factor", type=float, default=None, metavar="K", help="the inflation's decay "
                   "per pixel (per metre with --frame world); default 0.5 per pixel")
    p.add_argument("--cost-travel-multiplier", type=float, default=0.0, metavar="M", help="edge cost step * "
                   "(1 + M * c / 252); 0: shortest paths (2 is our recommendation for robots)")
    p.add_argument("--allow-unknown", action="store_true", help="unknown cells are passable (Nav2's cost 255)")
    p.add_argument("--mask", type=Path, metavar="FILE", help="keep-out / weighted mask image the size of the map "
                   "(0 free, 1-99 added cost, 100 keep-out, 255 unknown), or a map_server mask .yaml")
    p.add_argument("--mask-yaml", type=Path, metavar="FILE", help="with --mask: a map_server YAML converting it")
    p.add_argument("--out", type=Path, help="write a PNG of the map with the grid path, key nodes and smoothed path")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run_plan(args: argparse.Namespace) -> int:
    try:
        grid = load_map(args.map, mask=args.mask, mask_yaml=args.mask_yaml)
        result = plan(grid, args.start, args.goal, heuristic=args.heuristic, search=args.search,
                      smoothing=args.smoothing, robot_radius=args.robot_radius, frame=args.frame,
                      goal_tolerance=args.goal_tolerance, inflation_radius=args.inflation_radius,
                      cost_scaling_factor=args.cost_scaling_factor,
                      cost_travel_multiplier=args.cost_travel_multiplier, allow_unknown=args.allow_unknown)
    except PlannerError as exc:
        print(f"error ({exc.code}): {exc}", file=sys.stderr)
        return 2
    if args.out:
        from .render import encode_png, render

        args.out.write_bytes(encode_png(render(grid, result)))
    if args.json:
        print(json.dumps({
            "map_id": result.map_id, "waypoints": result.waypoints.round(3).tolist(),
            "key_nodes": result.key_nodes.tolist(), "path_length": result.path_length,
            "grid_path_length": result.grid_path_length, "key_path_length": result.key_path_length,
            "expansions": result.expansions, "apf_fallbacks": result.apf_fallbacks, "timings": result.timings,
            "path_cost": result.path_cost, "mean_cost": result.mean_cost, "max_cost": result.max_cost,
            "grid_path_cost": result.grid_path_cost, "min_clearance": result.min_clearance}))
        return 0
    t = result.timings
    print(f"map {args.map.name}: {grid.width}x{grid.height}, id {grid.map_id}")
    print(f"start {list(result.start)} -> goal {list(result.goal)}")
    print(f"running time      {t['total']:.2f} ms  (field {t['field']:.2f}, search {t['astar']:.2f}, "
          f"key nodes {t['keynodes']:.2f}, smoothing {t['smoothing']:.2f})")
    print(f"grid path length  {result.grid_path_length:.2f} px  ({len(result.grid_path)} cells, "
          f"{result.expansions} expansions)")
    print(f"key-node length   {result.key_path_length:.2f} px  ({len(result.key_nodes)} key nodes)")
    print(f"final path length {result.path_length:.2f} px  ({len(result.waypoints)} waypoints, "
          f"{result.apf_fallbacks} APF fallbacks, sharpest turn {result.max_turn_deg:.1f} deg)")
    print(f"costs             path cost {result.path_cost:.2f}, mean {result.mean_cost:.1f}, max "
          f"{result.max_cost:.0f}, min clearance {result.min_clearance:.2f} px")
    if result.goal_adjusted:
        print(f"goal moved from {list(result.requested_goal)} to {list(result.goal)} (goal tolerance)")
    if result.path_length_m is not None:
        print(f"in metres         final {result.path_length_m:.3f} m, grid {result.grid_path_length_m:.3f} m, "
              f"key nodes {result.key_path_length_m:.3f} m (resolution {grid.resolution} m/px)")
    if args.out:
        print(f"wrote {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m planner.cli", description=__doc__)
    add_plan_arguments(parser)
    return run_plan(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

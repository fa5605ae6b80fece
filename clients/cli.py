"""``fusion-planner client ...``: plan and upload from a shell, through the SDK.

    fusion-planner client plan --url URL MAP --start X,Y --goal X,Y [--out overlay.png] [options]
    fusion-planner client upload --url URL MAP [--mask MASK [--mask-yaml YAML]]

Also ``python -m clients.cli plan|upload ...``. ``MAP`` is a file (image or Moving AI ``.map``) or a map_id.
Exit status: 0 done, 2 the server refused the request (4xx: the message says which field), 1 the server
failed or could not be reached.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import typing
from pathlib import Path
from typing import Any

from ._sync import Planner
from .errors import APIConnectionError, APIStatusError, InvalidRequestError, PlannerError
from .models import PlanOptions

DEFAULT_URL = "http://127.0.0.1:8000"


def parse_point(text: str) -> tuple[float, float]:
    """``X,Y``: cells (integers), or metres with ``--frame world``; the SDK checks which."""
    try:
        x, y = (float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y numbers, got {text!r}") from None
    return x, y


def parse_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE``; the value is read as JSON when it parses (numbers, true/false), else as a string."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key.strip().replace("-", "_"), json.loads(value)
    except ValueError:
        return key.strip().replace("-", "_"), value


def _choices(name: str) -> list[str]:
    """The allowed values of a Literal option, read from the wire model (so the CLI cannot drift)."""
    todo, out = [PlanOptions.model_fields[name].annotation], []
    while todo:
        t = todo.pop()
        if typing.get_origin(t) is typing.Literal:
            out.extend(typing.get_args(t))
        else:
            todo.extend(typing.get_args(t))
    return out


def add_connection_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", default=os.environ.get("FUSION_URL", DEFAULT_URL),
                   help=f"the service's base URL (default: $FUSION_URL or {DEFAULT_URL})")
    p.add_argument("--api-key", default=os.environ.get("FUSION_API_KEY"),
                   help="sent as 'Authorization: Bearer KEY' (default: $FUSION_API_KEY)")
    p.add_argument("--timeout", type=float, default=60.0, metavar="S", help="client timeout in seconds")


def add_option_arguments(p: argparse.ArgumentParser) -> None:
    """The planner options as flags; left out means the server's default."""
    g = p.add_argument_group("planner options (default: the server's)")
    g.add_argument("--frame", choices=_choices("frame"), help="world: --start/--goal and lengths in metres "
                   "(maps with a resolution, e.g. ROS YAML maps)")
    g.add_argument("--goal-tolerance", type=float, metavar="D", help="plan to the nearest reachable cell "
                   "within D of a blocked or unreachable goal")
    g.add_argument("--heuristic", choices=_choices("heuristic"))
    g.add_argument("--search", choices=_choices("search"))
    g.add_argument("--smoothing", choices=_choices("smoothing"))
    g.add_argument("--robot-radius", type=float, metavar="CELLS")
    g.add_argument("--max-expansions", type=int, metavar="N")
    g.add_argument("--budget-s", dest="timeout_s", type=float, metavar="S", help="search wall-time budget")
    add_cost_arguments(g)
    g.add_argument("--option", "-o", dest="extra", type=parse_option, action="append", default=[],
                   metavar="KEY=VALUE", help="any other option, e.g. -o attractive_gain=2.0 (repeatable)")


COST_OPTIONS = ("inflation_radius", "cost_scaling_factor", "cost_travel_multiplier", "allow_unknown")


def _bool(text: str) -> bool:
    if text.lower() in ("true", "1", "yes", "on"):
        return True
    if text.lower() in ("false", "0", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def add_cost_arguments(g: Any) -> None:
    """The costmap options (Nav2's names; lengths in cells, metres with --frame world) and --mask."""
    g.add_argument("--inflation-radius", type=float, metavar="D", help="cells within D of an obstacle cost "
                   "252 * exp(-cost_scaling_factor * (d - robot_radius)); 0: no inflation")
    g.add_argument("--cost-scaling-factor", type=float, metavar="K", help="the inflation's decay per cell "
                   "(per metre with --frame world); default 0.5 per cell")
    g.add_argument("--cost-travel-multiplier", type=float, metavar="M", help="edge cost step * (1 + M * c / "
                   "252); 0: costs do not steer the path (2 is our recommendation for robots)")
    g.add_argument("--allow-unknown", type=_bool, nargs="?", const=True, metavar="BOOL",
                   help="unknown cells are passable, at Nav2's cost 255")


def options_from(args: argparse.Namespace) -> dict[str, Any]:
    opts = {k: getattr(args, k) for k in ("frame", "goal_tolerance", "heuristic", "search", "smoothing",
                                          "robot_radius", "max_expansions", "timeout_s", *COST_OPTIONS)
            if getattr(args, k, None) is not None}
    opts.update(dict(getattr(args, "extra", []) or []))
    return opts


def _map_arg(text: str) -> str:
    return text  # a path or a map_id; the SDK tells them apart


def add_client_commands(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``client plan`` and ``client upload`` to a parser's subcommands. Each sets ``func``:
    ``args.func(args)`` runs the command and returns the exit status."""
    client = subparsers.add_parser("client", help="talk to a running service (plan, upload)",
                                   description="Talk to a running fusion-planner service.")
    sub = client.add_subparsers(dest="client_command", metavar="COMMAND", required=True)

    plan = sub.add_parser("plan", help="plan a path on a map (uploaded once, by content)",
                          description="Plan one path; prints lengths and times, optionally writes the overlay.")
    plan.add_argument("map", type=_map_arg, metavar="MAP",
                      help="map file (PNG/JPEG/BMP/PGM/.map, or a ROS .yaml) or a map_id")
    plan.add_argument("--start", type=parse_point, required=True, metavar="X,Y")
    plan.add_argument("--goal", type=parse_point, required=True, metavar="X,Y")
    plan.add_argument("--out", type=Path, metavar="PNG", help="also write the plan drawn on the map (PNG)")
    plan.add_argument("--json", action="store_true", help="print the server's answer as JSON")
    add_mask_arguments(plan)
    add_connection_arguments(plan)
    add_option_arguments(plan)
    plan.set_defaults(func=run_plan)

    upload = sub.add_parser("upload", help="upload a map and print its id",
                            description="Upload a map; the id is the content hash, so uploading again is free.")
    upload.add_argument("map", type=_map_arg, metavar="MAP", help="map file (PNG/JPEG/BMP/PGM/.map)")
    upload.add_argument("--json", action="store_true", help="print the map's metadata as JSON")
    add_mask_arguments(upload)
    add_connection_arguments(upload)
    upload.set_defaults(func=run_upload)
    return client


def add_mask_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mask", metavar="FILE", help="keep-out / weighted mask the size of the map (image: 0 free, "
                   "1-99 added cost, 100 keep-out, 255 unknown; or a map_server mask .yaml)")
    p.add_argument("--mask-yaml", metavar="FILE", help="with --mask: a map_server YAML converting the mask image")


def _with_mask(planner: Planner, args: argparse.Namespace) -> str:
    """The map to plan on: the map itself, or (with --mask) the id of the map uploaded with its mask."""
    if getattr(args, "mask", None) is None:
        if getattr(args, "mask_yaml", None) is not None:
            raise InvalidRequestError("--mask-yaml needs --mask (the mask image)", details={"field": "mask_yaml"})
        return args.map
    return planner.upload_map(args.map, mask=args.mask, mask_yaml=args.mask_yaml).map_id


def _fail(exc: PlannerError) -> int:
    if isinstance(exc, APIStatusError):
        where = f"HTTP {exc.status}, {exc.code}" if exc.status else exc.code
        print(f"error: {exc.message} ({where})", file=sys.stderr)
        if exc.request_id and (exc.status or 0) >= 500:
            print(f"request id: {exc.request_id}", file=sys.stderr)
        return 1 if exc.status is not None and exc.status >= 500 else 2
    if isinstance(exc, APIConnectionError):
        print(f"error: {exc.message}", file=sys.stderr)
        return 1
    print(f"error: {exc.message} ({exc.code})", file=sys.stderr)  # refused before sending (bad option, file)
    return 2


def run_plan(args: argparse.Namespace) -> int:
    options = options_from(args)
    try:
        with Planner(args.url, api_key=args.api_key, timeout=args.timeout) as planner:
            map_ref = _with_mask(planner, args)
            t = time.perf_counter()
            result = planner.plan(map_ref, args.start, args.goal, **options)
            round_trip = (time.perf_counter() - t) * 1000.0
            if args.out:
                args.out.write_bytes(planner.render(result.map_id, args.start, args.goal, **options))
    except PlannerError as exc:
        return _fail(exc)
    if args.json:
        print(result.response.model_dump_json() if result.response is not None else "{}")
        return 0
    t = result.timings
    stages = ", ".join(f"{k} {v:.2f}" for k, v in t.items() if k != "total")
    print(f"map       {args.map} (map_id {result.map_id})")
    print(f"start     {list(result.start)} -> goal {list(result.goal)}")
    print(f"path      {result.path_length:.2f} cells, {len(result.waypoints)} waypoints, "
          f"{len(result.key_nodes)} key nodes")
    print(f"grid path {result.grid_path_length:.2f} cells   key-node path {result.key_path_length:.2f} cells")
    if result.path_cost is not None:
        clearance = "n/a" if result.min_clearance is None else f"{result.min_clearance:.2f}"
        print(f"costs     path cost {result.path_cost:.2f}, mean cost {result.mean_cost:.1f}, max cost "
              f"{result.max_cost:.0f}, min clearance {clearance} cells")
    print(f"planning  {result.run_time_ms:.2f} ms ({stages}); round trip {round_trip:.1f} ms, cache {result.cache}")
    if args.out:
        print(f"wrote     {args.out}")
    return 0


def run_upload(args: argparse.Namespace) -> int:
    try:
        with Planner(args.url, api_key=args.api_key, timeout=args.timeout) as planner:
            info = planner.upload_map(args.map, mask=args.mask, mask_yaml=args.mask_yaml)
    except PlannerError as exc:
        return _fail(exc)
    if args.json:
        print(info.model_dump_json())
        return 0
    print(info.map_id)
    res = f", {info.resolution} m/cell" if info.resolution else ""
    print(f"{info.width}x{info.height} cells, {info.free_fraction:.1%} free{res}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m clients.cli", description="fusion-planner client commands")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_client_commands(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] not in (["client"], ["-h"], ["--help"]):
        argv = ["client", *argv]  # `python -m clients.cli plan ...` is `... client plan ...`
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())

"""fusion-planner: A* + key nodes + artificial potential field path planning on 2D occupancy grids.

    grid = planner.load_map("map.png")
    result = planner.plan(grid, start=(25, 25), goal=(180, 280))
    result.waypoints, result.path_length, result.timings

    prepared = grid.prepare(robot_radius=2, inflation_radius=5, cost_scaling_factor=0.5)  # a costmap, once
    result = prepared.plan((25, 25), (180, 280), cost_travel_multiplier=2)
"""

from importlib import import_module
from typing import Any

# Names are imported on first use (PEP 562): `import planner.io` or `planner.errors` loads neither numba nor
# OpenCV, so the service's API process can sniff uploads and map errors without the compiled kernels.
_EXPORTS: dict[str, str] = {
    "CostParams": "costmap", "PreparedMap": "costmap",
    "BudgetExceededError": "errors", "GoalOccupiedError": "errors", "GoalOutsideMapError": "errors",
    "InvalidArgumentError": "errors", "InvalidMapError": "errors", "NoPathError": "errors",
    "PlannerError": "errors", "PlannerTimedOutError": "errors", "PointError": "errors",
    "StartOccupiedError": "errors", "StartOutsideMapError": "errors",
    "Grid": "grid",
    "load_map": "io", "load_ros_map": "io",
    "key_nodes": "keynodes", "line_of_sight": "keynodes",
    "cost_stats": "metrics", "max_turn_deg": "metrics", "max_turn_per_px": "metrics", "min_clearance": "metrics",
    "path_clearance": "metrics", "path_cost": "metrics", "path_length": "metrics",
    "Leg": "missions", "MissionResult": "missions", "plan_through": "missions", "stitch_legs": "missions",
    "PlanOptions": "options",
    "PatchResult": "patches", "apply_patches": "patches", "patch_grid": "patches",
    "PlanResult": "planning", "plan": "planning",
    "SearchResult": "search", "astar": "search",
    "SmoothResult": "smoothing", "smooth_apf": "smoothing",
    "validate_path": "validate",
}

__all__ = [
    "BudgetExceededError", "CostParams", "GoalOccupiedError", "GoalOutsideMapError", "Grid",
    "InvalidArgumentError", "InvalidMapError", "NoPathError", "PlanOptions", "PlanResult", "PlannerError",
    "PlannerTimedOutError", "PointError", "PreparedMap", "SearchResult", "SmoothResult", "StartOccupiedError",
    "StartOutsideMapError",
    "astar", "cost_stats", "key_nodes", "line_of_sight", "load_map", "load_ros_map", "max_turn_deg",
    "max_turn_per_px", "min_clearance", "path_clearance", "path_cost", "path_length", "plan", "smooth_apf",
    "Leg", "MissionResult", "PatchResult", "apply_patches", "patch_grid", "plan_through", "poses", "stitch_legs",
    "validate_path",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        try:  # a submodule: planner.search, planner.poses, ...
            return import_module(f"{__name__}.{name}")
        except ModuleNotFoundError:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)

"""fusion-planner: A* + key nodes + artificial potential field path planning on 2D occupancy grids.

    grid = planner.load_map("map.png")
    result = planner.plan(grid, start=(25, 25), goal=(180, 280))
    result.waypoints, result.path_length, result.timings

    prepared = grid.prepare(robot_radius=2, inflation_radius=5, cost_scaling_factor=0.5)  # a costmap, once
    result = prepared.plan((25, 25), (180, 280), cost_travel_multiplier=2)
"""

from . import poses
from .costmap import CostParams, PreparedMap
from .errors import (
                     BudgetExceededError,
                     GoalOccupiedError,
                     GoalOutsideMapError,
                     InvalidArgumentError,
                     InvalidMapError,
                     NoPathError,
                     PlannerError,
                     PlannerTimedOutError,
                     PointError,
                     StartOccupiedError,
                     StartOutsideMapError,
)
from .grid import Grid
from .io import load_map, load_ros_map
from .keynodes import key_nodes, line_of_sight
from .metrics import cost_stats, max_turn_deg, max_turn_per_px, min_clearance, path_clearance, path_cost, path_length
from .missions import Leg, MissionResult, plan_through, stitch_legs
from .options import PlanOptions
from .patches import PatchResult, apply_patches, patch_grid
from .plan import PlanResult, plan
from .search import SearchResult, astar
from .smoothing import SmoothResult, smooth_apf
from .validate import validate_path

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

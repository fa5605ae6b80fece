"""fusion-planner: A* + key nodes + artificial potential field path planning on 2D occupancy grids.

    grid = planner.load_map("map.png")
    result = planner.plan(grid, start=(25, 25), goal=(180, 280))
    result.waypoints, result.path_length, result.timings
"""

from .errors import (
                     BudgetExceededError,
                     GoalOccupiedError,
                     GoalOutsideMapError,
                     InvalidArgumentError,
                     InvalidMapError,
                     NoPathError,
                     PlannerError,
                     PointError,
                     StartOccupiedError,
                     StartOutsideMapError,
)
from .grid import Grid, load_map
from .keynodes import key_nodes, line_of_sight
from .metrics import max_turn_deg, max_turn_per_px, min_clearance, path_length
from .options import PlanOptions
from .plan import PlanResult, plan
from .rosmap import load_ros_map
from .search import SearchResult, astar
from .smoothing import SmoothResult, smooth_apf

__all__ = [
    "BudgetExceededError", "GoalOccupiedError", "GoalOutsideMapError", "Grid", "InvalidArgumentError",
    "InvalidMapError", "NoPathError", "PlanOptions", "PlanResult", "PlannerError", "PointError",
    "SearchResult", "SmoothResult", "StartOccupiedError", "StartOutsideMapError", "astar", "key_nodes",
    "line_of_sight", "load_map", "load_ros_map", "max_turn_deg", "max_turn_per_px", "min_clearance",
    "path_length", "plan", "smooth_apf",
]

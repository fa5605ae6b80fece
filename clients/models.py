"""Wire models of the fusion-planner HTTP API (pydantic v2), shared by the service and its clients.

This module imports nothing from the project (only pydantic and the standard library), so a client can
use it without numpy, numba or OpenCV. Points are ``[x, y]`` = [column, row], origin top-left, in cells.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Point = tuple[int, int]
FloatPoint = tuple[float, float]
# what a request may say: finite, and small enough for any integer conversion (a map is at most a few
# ten thousand cells wide; metres in the world frame are bounded the same way)
Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-1e9, le=1e9)]
InPoint = tuple[Coordinate, Coordinate]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Int64 = Annotated[int, Field(ge=-(2**63), le=2**63 - 1)]


class _Wire(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PlanOptions(_Wire):
    """The planner's options. Every field left out (or null) means "the planner's default"; the defaults
    and the range checks live in the planner (``planner.PlanOptions``), so they are not repeated here."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"heuristic": "octile", "smoothing": "apf", "robot_radius": 1.5}]})

    frame: Literal["pixel", "world"] | None = Field(
        None, description="pixel: start/goal are cells [x, y]; world: metres in the map's frame (ROS, y up; "
                          "needs a map with a resolution), and robot_radius / goal_tolerance are metres too")
    goal_tolerance: Finite | None = Field(
        None, description="a blocked or unreachable goal moves to the nearest reachable cell within this "
                          "distance (in the request's units); 0: never")
    heuristic: Literal["euclidean", "octile", "manhattan"] | None = Field(
        None, description="A* heuristic (planner default: euclidean)")
    smoothing: Literal["apf", "none"] | None = Field(
        None, description="apf: artificial potential field through the key nodes; none: the key-node path")
    search: Literal["jps", "astar"] | None = Field(None, description="jump point search or plain A*")
    robot_radius: Finite | None = Field(None, description="disc robot radius in cells (metres in the world "
                                                         "frame)")
    max_expansions: Int64 | None = Field(None, description="search expansion budget")
    timeout_s: Finite | None = Field(None, description="search wall-time budget in seconds "
                                                         "(the service's deadline applies as well)")
    attractive_gain: Finite | None = None
    repulsive_gain: Finite | None = None
    influence_distance: Finite | None = None
    goal_exponent: Finite | None = None
    step_size: Finite | None = None
    switch_radius: Finite | None = None
    max_turn_deg: Finite | None = None
    inflation_radius: Finite | None = Field(
        None, description="costmap: cells within this distance of an obstacle cost 252 * exp(-cost_scaling_factor"
                          " * (d - robot_radius)) (Nav2's inflation layer; cells, metres in the world frame); "
                          "planner default 0: no inflation")
    cost_scaling_factor: Finite | None = Field(
        None, description="the inflation's decay per unit length (per cell, per metre in the world frame); "
                          "planner default 0.5 per cell (Nav2's 10 per metre at 0.05 m)")
    cost_travel_multiplier: Finite | None = Field(
        None, description="edge cost step * (1 + m * c / 252), c the cost of the cell entered (Smac 2D); "
                          "planner default 0: costs do not steer the search")
    allow_unknown: bool | None = Field(
        None, description="unknown cells (cost 255) are passable at Nav2's cost 255 (planner default false; "
                          "Nav2's is true)")

    def planner_kwargs(self) -> dict[str, Any]:
        """Only the fields the caller set, so every other option keeps the planner's default."""
        return {k: v for k, v in self.model_dump(exclude_unset=True).items() if v is not None}


class PlanQuery(_Wire):
    """A plan request without the map (the ``request`` part of a multipart single-shot plan)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"start": [25, 25], "goal": [180, 280], "options": {"smoothing": "apf"}}]})

    start: InPoint = Field(description="[x, y]: integer cell (pixel frame) or metres (world frame)")
    goal: InPoint = Field(description="[x, y]: integer cell (pixel frame) or metres (world frame)")
    options: PlanOptions = Field(default_factory=PlanOptions)
    include_grid_path: bool = Field(False, description="also return the A* cell path (can be long)")


class PlanRequest(PlanQuery):
    """``POST /v1/plan`` with JSON: plan on a map uploaded before."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"map_id": "3f1c9a0e5b7d4c2a8e6f1b0d9c8a7e6f", "start": [25, 25], "goal": [180, 280],
                      "options": {"heuristic": "octile"}}]})

    map_id: str = Field(description="the id returned by POST /v1/maps")


class WorldPath(BaseModel):
    """The path in metres, for a map with a resolution (world points of the cell centres)."""

    start: FloatPoint
    goal: FloatPoint
    waypoints: list[FloatPoint]
    key_nodes: list[FloatPoint]
    path_length: float
    grid_path_length: float
    key_path_length: float


class PlanResponse(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "map_id": "3f1c9a0e5b7d4c2a8e6f1b0d9c8a7e6f", "start": [25, 25], "goal": [180, 280],
        "waypoints": [[25.0, 25.0], [26.0, 26.0], [180.0, 280.0]], "key_nodes": [[25, 25], [180, 280]],
        "grid_path": None, "path_length": 298.1, "grid_path_length": 301.7, "key_path_length": 297.4,
        "run_time_ms": 4.2, "timings": {"field": 0.0, "astar": 3.1, "keynodes": 0.2, "smoothing": 0.9,
                                        "total": 4.2},
        "expansions": 1234, "apf_fallbacks": 0, "max_turn_deg": 14.8, "min_clearance": 1.0, "cache": "hit"}]})

    map_id: str
    start: Point
    goal: Point
    waypoints: list[FloatPoint] = Field(description="the final path; first and last are start and goal")
    key_nodes: list[Point]
    grid_path: list[Point] | None = Field(None, description="only when include_grid_path is true")
    path_length: float
    grid_path_length: float
    key_path_length: float
    run_time_ms: float = Field(description="planning time in the worker, milliseconds")
    timings: dict[str, float] = Field(description="milliseconds per stage: field (preparing the map: distance "
                                                  "field, mask, costs; 0 when cached), astar, keynodes, "
                                                  "smoothing, total")
    expansions: int
    apf_fallbacks: int
    max_turn_deg: float
    max_turn_per_px: float | None = Field(None, description="largest heading change over any pixel of travel, "
                                                            "degrees per pixel")
    min_clearance: float | None = Field(None, description="the exact smallest distance from any point of the "
                                                          "final path (segments included) to the nearest "
                                                          "obstacle cell centre, in cells; null when undefined")
    path_cost: float | None = Field(None, description="the final path's cost: its length weighted by "
                                                      "1 + cost_travel_multiplier * c / 252 (the length when "
                                                      "the multiplier is 0)")
    mean_cost: float | None = Field(None, description="length-weighted mean Nav2 cell cost (0-254) along the "
                                                      "final path")
    max_cost: float | None = Field(None, description="the largest Nav2 cell cost (0-254) along the final path")
    grid_path_cost: float | None = Field(None, description="the search's edge-cost sum over the grid path "
                                                           "(its optimum)")
    search_used: Literal["jps+", "subgoals", "jps", "astar", "astar_costed"] | None = Field(
        None, description="the search that served the plan: jps+ (the map's precomputed jump tables), subgoals "
                          "(the map's subgoal graph), jps, astar, or astar_costed (every costmap with a "
                          "multiplier)")
    requested_goal: Point | None = Field(None, description="the goal cell asked for (``goal`` is the one "
                                                           "planned to)")
    goal_adjusted: bool = Field(False, description="goal_tolerance moved the goal to a reachable cell")
    world: WorldPath | None = Field(None, description="the path in metres, when the map has a resolution")
    cache: Literal["hit", "miss"] = Field(description="hit: the map and its distance field were already "
                                                      "in the worker that planned")


class ErrorDetail(BaseModel):
    """``code`` is stable (clients switch on it); extra keys name the offending field and value."""

    model_config = ConfigDict(extra="allow")

    code: str
    message: str
    request_id: str | None = None


class ErrorResponse(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"error": {
        "code": "start_outside_map", "message": "start [400, 10] is outside the map of size 320x320",
        "request_id": "5b0c8e5f2a8a4d4c9a51b0b0f0d2a1c3", "field": "start", "value": [400, 10]}}]})

    error: ErrorDetail


class BatchQuery(_Wire):
    start: InPoint
    goal: InPoint


class BatchRequest(_Wire):
    """Many start/goal pairs on one map with one set of options (at most the server's max_batch)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "map_id": "3f1c9a0e5b7d4c2a8e6f1b0d9c8a7e6f", "queries": [
            {"start": [25, 25], "goal": [180, 280]}, {"start": [30, 40], "goal": [50, 60]}],
        "options": {"smoothing": "none"}}]})

    map_id: str
    queries: list[BatchQuery] = Field(min_length=1)
    options: PlanOptions = Field(default_factory=PlanOptions)
    include_grid_path: bool = False


class BatchItem(BaseModel):
    """Exactly one of ``result`` and ``error`` is set."""

    index: int
    result: PlanResponse | None = None
    error: ErrorDetail | None = None


class BatchResponse(BaseModel):
    map_id: str
    items: list[BatchItem]
    succeeded: int
    failed: int


class MapInfo(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "map_id": "3f1c9a0e5b7d4c2a8e6f1b0d9c8a7e6f", "width": 320, "height": 320, "free_fraction": 0.62,
        "resolution": None, "nbytes": 115200}]})

    map_id: str = Field(description="content hash of the occupancy: the same cells always get the same id")
    width: int
    height: int
    free_fraction: float
    resolution: float | None = Field(None, description="metres per cell when the format gives one")
    origin: list[float] | None = Field(None, description="world pose [x, y, yaw] of the lower-left corner of "
                                                         "the lower-left cell (ROS maps)")
    nbytes: int = Field(description="bytes the service holds for this map")


class MapList(BaseModel):
    """``GET /v1/maps``: the caller's maps (with API keys, the maps uploaded under the caller's key)."""

    maps: list[MapInfo]


class Health(BaseModel):
    status: Literal["ok"]


class Readiness(BaseModel):
    status: Literal["ready", "starting"]
    workers: int
    workers_ready: int
    store: dict[str, Any] = Field(default_factory=dict, description="the map store: kind (memory or redis), "
                                                                     "available, and the error if not")

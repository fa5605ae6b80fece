"""The planner's exceptions.

    PlannerError                 (code: str, stable; the service maps it to an HTTP status)
     +-- InvalidMapError         invalid_map
     +-- InvalidArgumentError    invalid_argument     (an option or point that is malformed or out of range)
     +-- PointError
     |    +-- StartOutsideMapError   start_outside_map
     |    +-- GoalOutsideMapError    goal_outside_map
     |    +-- StartOccupiedError     start_occupied
     |    +-- GoalOccupiedError      goal_occupied
     +-- NoPathError             no_path
     +-- BudgetExceededError     budget_exceeded      (expansion or time budget)
          +-- PlannerTimedOutError   budget_exceeded  (the time budget, ``timeout_s``: a caller that set it
                                                       for its own deadline catches this class)

Every error carries ``code`` and ``details`` (a small JSON-able dict naming the offending field and value).
"""

from __future__ import annotations

from typing import Any


class PlannerError(Exception):
    code = "planner_error"

    def __init__(self, message: str, **details: Any) -> None:
        super().__init__(message)
        self.message = message
        self.details = details


class InvalidMapError(PlannerError):
    code = "invalid_map"


class InvalidArgumentError(PlannerError):
    code = "invalid_argument"


class PointError(PlannerError):
    """A start or goal point that cannot be planned from or to."""


class StartOutsideMapError(PointError):
    code = "start_outside_map"


class GoalOutsideMapError(PointError):
    code = "goal_outside_map"


class StartOccupiedError(PointError):
    code = "start_occupied"


class GoalOccupiedError(PointError):
    code = "goal_occupied"


class NoPathError(PlannerError):
    code = "no_path"


class BudgetExceededError(PlannerError):
    code = "budget_exceeded"


class PlannerTimedOutError(BudgetExceededError):
    """The search's time budget (``timeout_s``) ran out. Same code as any budget (a caller's own
    ``timeout_s`` is a budget like ``max_expansions``); the service, which sets ``timeout_s`` to what is
    left of a request's deadline, tells its own deadline apart by this class."""


ERRORS_BY_CODE: dict[str, type[PlannerError]] = {
    cls.code: cls
    for cls in (
        InvalidMapError,
        InvalidArgumentError,
        StartOutsideMapError,
        GoalOutsideMapError,
        StartOccupiedError,
        GoalOccupiedError,
        NoPathError,
        BudgetExceededError,
    )
}

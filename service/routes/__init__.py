"""One router per resource, gathered once with the version prefix."""

from fastapi import APIRouter

from . import health, maps, plan

api = APIRouter(prefix="/v1")
api.include_router(maps.router)
api.include_router(plan.router)

__all__ = ["api", "health"]

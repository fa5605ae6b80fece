"""One router per resource, gathered once with the version prefix."""

from fastapi import APIRouter

from clients.models import ErrorResponse

from . import health, maps, missions, plan

api = APIRouter(prefix="/v1", responses={401: {"model": ErrorResponse, "description": "no valid API key (only "
                                               "when the service has FUSION_API_KEYS)"}})
api.include_router(maps.router)
api.include_router(plan.router)
api.include_router(missions.router)

__all__ = ["api", "health"]

"""Service settings: one class, read from ``FUSION_*`` environment variables (and CLI flags)."""

from __future__ import annotations

import os
from functools import lru_cache
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Every field is also the environment variable ``FUSION_<NAME>`` (docs/service.md has the table)."""

    model_config = SettingsConfigDict(env_prefix="FUSION_", extra="ignore")

    host: str = Field("127.0.0.1", description="address to listen on")
    port: int = Field(8000, ge=0, le=65535, description="port to listen on")
    workers: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=1, le=256,
                         description="planner worker processes (default: the CPU count)")
    backlog: int = Field(32, ge=0, description="plans that may wait for a busy pool before 503 overloaded")
    request_timeout_s: float = Field(30.0, gt=0, description="per-request deadline for planning (504 past it)")
    kill_grace_s: float = Field(2.0, ge=0, description="a worker still busy this long after a deadline is "
                                                       "killed and replaced")
    retry_after_s: int = Field(1, ge=0, description="Retry-After seconds sent with 503")
    max_upload_bytes: int = Field(32 * 2**20, ge=1, description="largest request body / map file in bytes")
    max_map_pixels: int = Field(16_000_000, ge=1, description="largest map (width x height), checked from "
                                                              "the image header before decoding")
    max_batch: int = Field(256, ge=1, description="most queries in one POST /v1/plan/batch")
    store_bytes: int = Field(512 * 2**20, ge=1, description="map store LRU bound (main process), bytes; with "
                                                            "Redis, the local LRU in front of it")
    redis_url: str | None = Field(None, description="share uploaded maps between replicas through this Redis "
                                                    "(e.g. redis://redis:6379/0); unset: in-memory store")
    map_ttl_s: int = Field(86400, ge=0, description="with Redis: seconds an uploaded map lives (0: forever); "
                                                    "uploading it again restarts the clock")
    store_timeout_s: float = Field(0.5, gt=0, description="with Redis: connect/read timeout per call")
    worker_cache_bytes: int = Field(512 * 2**20, ge=1, description="per-worker LRU of decoded maps and "
                                                                   "distance fields, bytes")
    start_method: Literal["spawn", "forkserver"] = Field("spawn", description="multiprocessing start method")
    debug_endpoints: bool = Field(False, description="expose GET /v1/_debug/workers (worker pids), for tests")
    log_level: str = Field("info", description="uvicorn/service log level")


@lru_cache
def get_settings() -> Settings:
    return Settings()

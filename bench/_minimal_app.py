"""The reference for bench/service.py: the least a FastAPI endpoint can do for a plan request, validate a
small JSON body with pydantic and return a ready JSON answer of a plan's size (~7.8 KB).

    python -m uvicorn bench._minimal_app:app --http httptools --host 127.0.0.1 --port 8100
"""

from __future__ import annotations

import orjson
from fastapi import FastAPI, Response
from pydantic import BaseModel, Field

ANSWER_BYTES = 7800


class Query(BaseModel):
    map_id: str = Field(pattern=r"^[0-9a-f]{32}$")
    start: list[int] = Field(min_length=2, max_length=2)
    goal: list[int] = Field(min_length=2, max_length=2)
    options: dict = Field(default_factory=dict)


def _answer() -> bytes:
    """A plan-shaped answer padded to ANSWER_BYTES: made once, served as is."""
    path = [[i, i + 1] for i in range(600)]
    body = {"map_id": "0" * 32, "path": path, "path_length": 1.0, "run_time_ms": 0.5, "key_nodes": []}
    raw = orjson.dumps(body)
    while len(raw) > ANSWER_BYTES:
        body["path"].pop()
        raw = orjson.dumps(body)
    return raw[:-1] + b',"pad":"' + b"x" * max(0, ANSWER_BYTES - len(raw) - 9) + b'"}'


ANSWER = _answer()
app = FastAPI()


@app.get("/healthz")
async def healthz() -> dict:
    return {"status": "ok"}


@app.post("/v1/plan")
async def plan(query: Query) -> Response:
    return Response(ANSWER, media_type="application/json")

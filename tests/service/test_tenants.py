"""What one tenant can learn of another's maps with FUSION_API_KEYS (issue 11, item 8, store and route side):
nothing from the status, body or headers of an upload, a lookup, a listing or a delete, nor from the time
a lookup takes or the replica's cache. In memory, and with the Redis store against a real redis-server with
two store instances (two replicas)."""

from __future__ import annotations

import asyncio
import statistics
import time
from collections.abc import Iterator
from types import SimpleNamespace

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_testlib import RedisServer, png, wait_ready, wall_map

from service.app import create_app
from service.auth import ApiKeys, principal_of
from service.config import Settings
from service.deps import get_map
from service.errors import ApiError
from service.store import RedisMapStore, StoredMap

A, B = {"Authorization": "Bearer key-a"}, {"Authorization": "Bearer key-b"}
PLAN = {"start": [2, 30], "goal": [60, 30]}
_VARYING = {"x-request-id", "date"}  # differ between any two answers


@pytest.fixture(scope="module")
def redis_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    server = RedisServer(tmp_path_factory.mktemp("redis-tenants"))
    server.start()
    yield server
    server.stop()


def _apps(redis_url: str | None, replicas: int) -> Iterator[list[TestClient]]:
    clients = []
    try:
        for _ in range(replicas):
            settings = Settings(workers=1, api_keys=["key-a", "key-b"], redis_url=redis_url, map_ttl_s=120)
            c = TestClient(create_app(settings), raise_server_exceptions=False)
            c.__enter__()
            clients.append(c)
            wait_ready(c)
        yield clients
    finally:
        for c in clients:
            c.__exit__(None, None, None)


@pytest.fixture(scope="module", params=["memory", "redis"])
def replicas(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[TestClient]]:
    """[replica 1, replica 2]: in memory the same app twice; with Redis two apps sharing a redis-server."""
    if request.param == "memory":
        for (c,) in _apps(None, 1):
            yield [c, c]
    else:
        server = RedisServer(tmp_path_factory.mktemp("redis-replicas"))
        server.start()
        try:
            yield from _apps(server.url, 2)
        finally:
            server.stop()


def unique_map(seed: int) -> np.ndarray:
    free = wall_map()
    free[1 + seed % 60, 1 + seed // 60] = False  # a map no other test uploads
    return free


def upload(c: TestClient, free: np.ndarray, headers: dict) -> object:
    return c.post("/v1/maps", files={"file": ("m.png", png(free))}, headers=headers)


def same_answer(one, two) -> None:  # type: ignore[no-untyped-def]
    assert one.status_code == two.status_code, (one.text, two.text)
    assert one.content == two.content
    assert {k: v for k, v in one.headers.items() if k not in _VARYING} == \
           {k: v for k, v in two.headers.items() if k not in _VARYING}


def test_uploading_another_tenants_map_answers_as_if_nobody_had_it(replicas: list[TestClient]) -> None:
    one, two = replicas
    free = unique_map(1)
    first = upload(two, free, B)  # nobody had it
    assert first.status_code == 201 and first.headers["location"] == f"/v1/maps/{first.json()['map_id']}"
    assert upload(two, free, B).status_code == 200  # B had it: the only case that says "already known"
    assert two.delete(f"/v1/maps/{first.json()['map_id']}", headers=B).status_code == 204
    assert upload(one, free, A).status_code == 201  # now A has it, on the other replica
    second = upload(two, free, B)  # B uploads what A holds
    same_answer(first, second)
    assert upload(two, free, B).status_code == 200 and upload(one, free, A).status_code == 200


def test_lookups_listings_and_deletes_of_another_tenants_map_are_those_of_an_unknown_id(
        replicas: list[TestClient]) -> None:
    one, two = replicas
    map_id = upload(one, unique_map(2), A).json()["map_id"]
    unknown = "f" * len(map_id)
    for method, path, kw in (("GET", "/v1/maps/{}", {}), ("GET", "/v1/maps/{}/image", {}),
                             ("DELETE", "/v1/maps/{}", {}),
                             ("POST", "/v1/plan", {"json": {"map_id": "{}", **PLAN}}),
                             ("POST", "/v1/plan/batch", {"json": {"map_id": "{}", "queries": [PLAN]}}),
                             ("GET", "/v1/plan/render", {"params": {"map_id": "{}", "start": "2,30",
                                                                    "goal": "60,30"}})):
        def ask(map_id: str, method=method, path=path, kw=kw):  # type: ignore[no-untyped-def]
            filled = {k: ({f: (v.format(map_id) if v == "{}" else v) for f, v in part.items()})
                      for k, part in kw.items()}
            return two.request(method, path.format(map_id), headers=B, **filled)

        foreign, missing = ask(map_id), ask(unknown)
        assert foreign.status_code == missing.status_code == 404, (method, path, foreign.text)
        f_err, m_err = foreign.json()["error"], missing.json()["error"]
        assert f_err.pop("request_id") and m_err.pop("request_id")
        assert f_err == {k: (v.replace(unknown, map_id) if isinstance(v, str) else v) for k, v in m_err.items()}
        assert {k: v for k, v in foreign.headers.items() if k not in _VARYING | {"content-length"}} == \
               {k: v for k, v in missing.headers.items() if k not in _VARYING | {"content-length"}}
    assert map_id not in [m["map_id"] for m in two.get("/v1/maps", headers=B).json()["maps"]]
    store = two.app.state.fusion.store
    if store.remote:  # the map is A's, uploaded on replica one: B's probes did not bring it to replica two
        assert not store.local.holds(map_id)
    assert two.get(f"/v1/maps/{map_id}", headers=A).status_code == 200  # B's delete took nothing from A


def test_foreign_probes_do_not_touch_the_memory_lru() -> None:
    app = create_app(Settings(workers=1, api_keys=["key-a", "key-b"]))
    with TestClient(app) as c:
        wait_ready(c)
        ids = [upload(c, unique_map(10 + i), A).json()["map_id"] for i in range(3)]
        store = c.app.state.fusion.store
        before = list(store._items)
        for map_id in (ids[0], ids[1], ids[0]):  # a lookup by an owner would move each to the end
            assert c.get(f"/v1/maps/{map_id}", headers=B).status_code == 404
        assert list(store._items) == before  # the oldest is still the first to go
        assert c.get(f"/v1/maps/{ids[0]}", headers=A).status_code == 200
        assert list(store._items) == [*before[1:], ids[0]]  # (an owner's lookup does move it)


def _probe_state(store: RedisMapStore) -> SimpleNamespace:
    return SimpleNamespace(store=store, keys=ApiKeys(["key-a", "key-b"]))


def _lookup(state: SimpleNamespace, map_id: str, principal: str) -> StoredMap:
    """``deps.get_map`` as a route calls it (the Redis call in a thread off the event loop)."""
    return asyncio.run(get_map(state, map_id, principal=principal))  # type: ignore[arg-type]


def _probe(state: SimpleNamespace, map_id: str, principal: str) -> float:
    t0 = time.perf_counter()
    with pytest.raises(ApiError) as e:
        _lookup(state, map_id, principal)
    assert e.value.code == "map_not_found"
    return time.perf_counter() - t0


def _command_calls(store: RedisMapStore) -> dict[str, int]:
    stats = store._redis.info("commandstats")
    return {k: v["calls"] for k, v in stats.items() if k not in ("cmdstat_info", "cmdstat_config")}


def test_a_foreign_id_costs_what_an_unknown_id_costs_with_redis(redis_server: RedisServer) -> None:
    """Replica one holds 71 maps of A's (1000x1000, random: ~125 kB each in Redis); B probes each once on
    replica two, interleaved with as many unknown ids. Both cases make the same Redis commands (counted by
    Redis itself), their median times are within a factor 2 of each other (before the fix a foreign probe
    fetched and decoded the map), and replica two keeps nothing for B."""
    one = RedisMapStore(redis_server.url, ttl_s=120, local_bytes=256 << 20)
    two = RedisMapStore(redis_server.url, ttl_s=120, local_bytes=256 << 20)
    a, b = principal_of("key-a"), principal_of("key-b")
    rng = np.random.default_rng(11)
    foreign = [StoredMap.from_free(f"e{i:031x}", rng.random((1000, 1000)) < 0.7) for i in range(71)]
    for item in foreign:
        assert one.put(item, a)
    unknown = [f"d{i:031x}" for i in range(71)]
    state = _probe_state(two)
    _probe(state, foreign[70].map_id, b)  # warm up (the script is loaded once per connection)
    _probe(state, unknown[70], b)

    two._redis.config_resetstat()
    for item in foreign[50:70]:
        _probe(state, item.map_id, b)
    foreign_calls = _command_calls(two)
    two._redis.config_resetstat()
    for map_id in unknown[50:70]:
        _probe(state, map_id, b)
    assert _command_calls(two) == foreign_calls and foreign_calls, foreign_calls

    foreign_t, unknown_t = [], []
    for item, map_id in zip(foreign[:50], unknown[:50]):
        foreign_t.append(_probe(state, item.map_id, b))
        unknown_t.append(_probe(state, map_id, b))
    f, u = statistics.median(foreign_t), statistics.median(unknown_t)
    assert max(f, u) / min(f, u) < 2.0, (f, u)
    assert len(two.local) == 0 and two.local.nbytes == 0  # nothing fetched for B

    item = foreign[0]
    got = _lookup(state, item.map_id, a)
    assert got == item and len(two.local) == 1  # the owner gets it, and it is kept from then on
    assert _lookup(state, item.map_id, a) is got
    _probe(state, item.map_id, b)  # held here now, and still not B's
    assert not two.local.owns(item.map_id, b)


def test_probing_another_tenants_maps_on_a_second_replica(redis_server: RedisServer, tmp_path) -> None:
    """The issue's setting: two real servers with keys sharing a redis-server. A uploads 30 maps
    (2000x2000, random: ~0.5 MB each in Redis) to replica one; B probes each once on replica two,
    interleaved with 30 unknown ids: the same 404, median times within a factor 2 (before the fix: about
    9.6 ms against 2.0 ms here, the foreign probe fetching and decoding the map), and replica two's store
    stays empty."""
    import httpx
    from service_testlib import run_server

    env = {"FUSION_API_KEYS": "key-a,key-b", "FUSION_REDIS_URL": redis_server.url, "FUSION_MAP_TTL_S": "120"}
    rng = np.random.default_rng(12)
    with run_server(tmp_path, workers=1, env=env) as (one_url, _), \
            run_server(tmp_path, workers=1, env=env) as (two_url, _), \
            httpx.Client(base_url=one_url, timeout=30, headers=A) as one, \
            httpx.Client(base_url=two_url, timeout=30, headers=B) as two:
        ids = []
        for _ in range(30):
            r = one.post("/v1/maps", files={"file": ("r.png", png(rng.random((2000, 2000)) < 0.7))})
            assert r.status_code == 201, r.text
            ids.append(r.json()["map_id"])
        unknown = [f"c{i:031x}" for i in range(30)]
        two.get(f"/v1/maps/{unknown[0]}")  # warm up the connection and the script
        foreign_t, unknown_t = [], []
        for map_id, other in zip(ids, unknown):
            for probe, times in ((map_id, foreign_t), (other, unknown_t)):
                t0 = time.perf_counter()
                r = two.get(f"/v1/maps/{probe}")
                times.append(time.perf_counter() - t0)
                assert r.status_code == 404 and r.json()["error"]["code"] == "map_not_found"
        f, u = statistics.median(foreign_t), statistics.median(unknown_t)
        assert max(f, u) / min(f, u) < 2.0, (f, u)
        metrics = two.get("/metrics").text
        assert "\nfusion_store_maps 0.0\n" in metrics and 'fusion_cache_bytes{cache="store"} 0.0' in metrics
        assert one.get(f"/v1/maps/{ids[0]}").status_code == 200  # (A's maps are there)

"""The shared map store against a real redis-server: two service instances on 127.0.0.1, faults included."""

from __future__ import annotations

import json
import time
import zlib

import httpx
import numpy as np
import pytest
from service_testlib import RedisServer, png, run_server, wall_map

from service.store import COSTED, RedisMapStore, StoredMap, StoreUnavailable

PLAN = {"start": [2, 30], "goal": [60, 30]}


@pytest.fixture()
def redis_server(tmp_path):
    server = RedisServer(tmp_path)
    server.start()
    yield server
    server.stop()


def upload(c: httpx.Client, free: np.ndarray) -> httpx.Response:
    return c.post("/v1/maps", files={"file": ("m.png", png(free), "image/png")})


def test_store_round_trip_and_ttl(redis_server):
    store = RedisMapStore(redis_server.url, ttl_s=1, local_bytes=1 << 20)
    item = StoredMap.from_free("a" * 32, wall_map(), resolution=0.05, origin=(1.0, 2.0, 0.0))
    assert store.put(item) and not store.put(item)  # new, then known
    other = RedisMapStore(redis_server.url, ttl_s=1, local_bytes=1 << 20)  # another replica
    got = other.get(item.map_id)
    assert got == item and np.array_equal(got.free(), wall_map())
    assert other.status() == {"kind": "redis", "available": True}
    time.sleep(1.2)
    assert other.get(item.map_id) is None and store.get(item.map_id) is None  # expired everywhere
    redis_server.stop()
    with pytest.raises(StoreUnavailable):
        other.get("b" * 32)
    assert other.status()["available"] is False


def _decode_before_cost_layers(data: bytes) -> tuple[dict, bytes]:
    """What a replica from before cost layers read of a stored map (StoredMap.decode at e431010^): the JSON
    line and one zlib stream of packed cells (zlib ignores what follows the stream)."""
    head, _, body = data.partition(b"\n")
    return json.loads(head), zlib.decompress(body)


def test_a_replica_from_before_cost_layers_reads_binary_maps_and_fails_on_costed_ones(redis_server):
    """Sharing Redis during a rolling upgrade: an older replica reads the binary maps this one stores, and
    fails on a map with a cost layer (keep-out) instead of planning on its bare occupancy."""
    free = wall_map()
    costs = np.where(free, 0, 254).astype(np.uint8)
    costs[10:20, 10:20] = 254  # a keep-out square, lethal as a mask's 100 is
    binary = StoredMap.from_free("b" * 32, free, resolution=0.05)
    costed = StoredMap.from_free("c" * 32, free, resolution=0.05, costs=costs)
    store = RedisMapStore(redis_server.url, ttl_s=60, local_bytes=1 << 20)
    for item in (binary, costed):
        store.put(item)
    raw = {item.map_id: store._redis.get(RedisMapStore.PREFIX + item.map_id) for item in (binary, costed)}
    meta, packed = _decode_before_cost_layers(raw[binary.map_id])
    assert meta["map_id"] == binary.map_id and packed == binary.packed
    with pytest.raises(ValueError):  # without the costed marker it read the occupancy, cost layer dropped
        _decode_before_cost_layers(raw[costed.map_id])
    other = RedisMapStore(redis_server.url, ttl_s=60, local_bytes=1 << 20)  # this version reads both
    got = other.get(costed.map_id)
    assert got == costed and np.array_equal(got.cost_grid(), costs) and other.get(binary.map_id) == binary


def test_two_replicas_share_maps_and_survive_faults(redis_server, tmp_path):
    env = {"FUSION_REDIS_URL": redis_server.url, "FUSION_MAP_TTL_S": "0"}
    with run_server(tmp_path, workers=1, env=env) as (a_url, a_proc), \
            run_server(tmp_path, workers=1, env=env) as (b_url, _):
        a, b = httpx.Client(base_url=a_url, timeout=20), httpx.Client(base_url=b_url, timeout=20)
        with a, b:
            r = upload(a, wall_map())
            assert r.status_code == 201
            map_id = r.json()["map_id"]
            assert upload(b, wall_map()).status_code == 200  # B knows it through Redis
            r = b.post("/v1/plan", json={"map_id": map_id, **PLAN})
            assert r.status_code == 200, r.text
            assert b.get("/readyz").json()["store"] == {"kind": "redis", "available": True}

            a_proc.terminate()  # replica A goes away: B carries on
            a_proc.wait(15)
            assert b.post("/v1/plan", json={"map_id": map_id, **PLAN}).status_code == 200

            redis_server.stop()  # Redis goes down
            assert b.post("/v1/plan", json={"map_id": map_id, **PLAN}).status_code == 200  # cached here
            other = wall_map(gap=False)
            other[10, 10] = False
            for r in (upload(b, other), b.post("/v1/plan", json={"map_id": "f" * 32, **PLAN})):
                assert r.status_code == 503, r.text
                assert r.json()["error"]["code"] == "store_unavailable" and r.headers["Retry-After"]
            ready = b.get("/readyz")
            assert ready.status_code == 200 and ready.json()["store"]["available"] is False

            redis_server.start()  # back, and empty
            time.sleep(1.1)  # past the store's short circuit
            assert b.post("/v1/plan", json={"map_id": map_id, **PLAN}).status_code == 200
            r = upload(b, other)
            assert r.status_code == 201, r.text
            assert b.get("/readyz").json()["store"]["available"] is True


def test_ttl_expiry_gives_map_not_found(redis_server, tmp_path):
    env = {"FUSION_REDIS_URL": redis_server.url, "FUSION_MAP_TTL_S": "1"}
    with run_server(tmp_path, workers=1, env=env) as (url, _), httpx.Client(base_url=url, timeout=20) as c:
        map_id = upload(c, wall_map()).json()["map_id"]
        assert c.post("/v1/plan", json={"map_id": map_id, **PLAN}).status_code == 200
        time.sleep(1.3)
        r = c.post("/v1/plan", json={"map_id": map_id, **PLAN})
        assert r.status_code == 404 and r.json()["error"]["code"] == "map_not_found"


def _corrupt_entries(good: StoredMap) -> dict[str, bytes]:
    """Stored bytes no version writes: each must be refused before the claimed map is built."""
    meta = {"map_id": good.map_id, "width": good.width, "height": good.height,
            "free_fraction": good.free_fraction, "resolution": None, "origin": None}

    def entry(change: dict, body: bytes | None = None) -> bytes:
        return json.dumps({**meta, **change}).encode() + b"\n" + (zlib.compress(good.packed) if body is None else body)

    return {
        "garbage": b"garbage",
        "empty": b"",
        "json only": json.dumps(meta).encode(),
        "not zlib": entry({}, b"not zlib at all"),
        "width a string": entry({"width": "64"}),
        "negative height": entry({"height": -64}),
        "cells too few": entry({}, zlib.compress(good.packed[:-3])),
        "a huge claim": entry({"width": 100_000, "height": 100_000}, zlib.compress(b"\0" * 512)),
        "another map's id": entry({"map_id": "f" * 32}),
        "costs_bytes past the end": entry({"costs_bytes": 10**6}),
        "a cost layer of the wrong size": b"fusion-map costed\n" + entry({"costs_bytes": 12}) + zlib.compress(b"x"),
    }


def test_every_entry_a_version_wrote_still_decodes() -> None:
    """The checks refuse corrupt entries only: a costed map from before the COSTED line, and this version's
    binary and costed ones, decode as they were stored."""
    free = wall_map()
    costs = np.where(free, 0, 254).astype(np.uint8)
    costed = StoredMap.from_free("c" * 32, free, resolution=0.05, origin=(1.0, 2.0, 0.5), costs=costs)
    binary = StoredMap.from_free("b" * 32, free)
    assert StoredMap.decode(costed.encode(), costed.map_id) == costed
    assert StoredMap.decode(binary.encode(), binary.map_id) == binary
    assert StoredMap.decode(costed.encode().removeprefix(COSTED), costed.map_id) == costed
    for data in _corrupt_entries(binary).values():
        with pytest.raises(ValueError, match="unreadable"):
            StoredMap.decode(data, binary.map_id)


def test_an_unreadable_entry_is_a_503_naming_the_map_and_nothing_else_stops(redis_server, tmp_path):
    """A corrupt entry in Redis (or one another version wrote) was a 500, or, claiming a huge map, a worker
    planning into its deadline and an API thread building a 10 GB array: now a 503 naming the map, at once,
    with no short circuit for the other maps; deleting and uploading the map again mends it."""
    free = wall_map()
    with run_server(tmp_path, workers=1, env={"FUSION_REDIS_URL": redis_server.url}) as (url, _), \
            httpx.Client(base_url=url, timeout=20) as c:
        kept = upload(c, free).json()["map_id"]  # held by this replica
        good = StoredMap.from_free("e" * 32, free)
        raw = RedisMapStore(redis_server.url, ttl_s=0, local_bytes=1 << 20)._redis
        for name, data in _corrupt_entries(good).items():
            map_id = f"{len(name):02d}{name.replace(' ', '')[:30]:0<30}"
            raw.set(RedisMapStore.PREFIX + map_id, data.replace(good.map_id.encode(), map_id.encode()))
            t0 = time.monotonic()
            for path, kw in (("/v1/plan", {"json": {"map_id": map_id, **PLAN}}), (f"/v1/maps/{map_id}", None)):
                r = c.post(path, **kw) if kw else c.get(path)
                assert r.status_code == 503, (name, r.status_code, r.text[:300])
                err = r.json()["error"]
                assert err["code"] == "store_unavailable" and map_id in err["message"] \
                    and "unreadable" in err["message"], (name, err)
            assert time.monotonic() - t0 < 5, name
            assert c.post("/v1/plan", json={"map_id": kept, **PLAN}).status_code == 200, name  # no short circuit
        raw.set(RedisMapStore.PREFIX + good.map_id, b"garbage")
        assert c.delete(f"/v1/maps/{good.map_id}").status_code == 204
        r = c.post("/v1/maps", files={"file": ("m.png", png(free), "image/png")})
        assert r.status_code in (200, 201) and c.post("/v1/plan", json={"map_id": r.json()["map_id"], **PLAN}) \
            .status_code == 200


def test_an_error_redis_answers_fails_that_call_only(redis_server):
    """Out of memory, a key of another type: Redis answers, so the next call still tries it (a connection
    failure opens the short circuit; an answered error used to, shutting Redis off for a second for all)."""
    store = RedisMapStore(redis_server.url, ttl_s=0, local_bytes=1 << 20)
    item = StoredMap.from_free("d" * 32, wall_map())
    store.put(item)
    store.local.delete(item.map_id)  # so reading it asks Redis
    store._redis.delete(RedisMapStore.PREFIX + "w" * 32)
    store._redis.rpush(RedisMapStore.PREFIX + "w" * 32, "a list, not a map")
    with pytest.raises(StoreUnavailable) as info:
        store.get("w" * 32)
    assert "WRONGTYPE" not in str(info.value)  # Redis's own words stay in the log
    assert store.get(item.map_id) == item  # tried at once, not failed fast


def test_a_full_redis_refuses_new_maps_and_still_serves_the_ones_it_holds(redis_server):
    """Found by the session-10 audit: past maxmemory (noeviction) every replica but the uploader's got a 503
    for every map Redis held, because its GET and PTTL went inside MULTI/EXEC, which Redis then refuses whole,
    and uploading a map Redis held was a 503 too. Now reads and such uploads work while writes get their 503;
    uploads work again once Redis has room."""
    store = RedisMapStore(redis_server.url, ttl_s=0, local_bytes=1 << 20)
    other = RedisMapStore(redis_server.url, ttl_s=0, local_bytes=1 << 20)  # another replica
    rng = np.random.default_rng(5)
    held = StoredMap.from_free("e" * 32, rng.random((256, 256)) > 0.3)
    owned = StoredMap.from_free("g" * 32, rng.random((256, 256)) > 0.3)
    store.put(held)
    store.put(owned, owner="alice")
    used = int(store._redis.info("memory")["used_memory"])
    store._redis.config_set("maxmemory-policy", "noeviction")
    store._redis.config_set("maxmemory", str(used + 1))
    try:
        with pytest.raises(StoreUnavailable):
            store.put(StoredMap.from_free("f" * 32, rng.random((256, 256)) > 0.3))
        assert other.get(held.map_id) == held  # read by a replica that must fetch it
        assert other.get_owned(owned.map_id, "alice") == owned  # and with API keys (a script)
        # uploading a map Redis holds again (a single-shot plan sends it every time) is known, not a 503
        assert other.put(held) is False and other.put(owned, owner="alice") is False
        with pytest.raises(StoreUnavailable):  # a new owner must be written: refused
            other.put(owned, owner="bob")
    finally:
        store._redis.config_set("maxmemory", "0")
    assert store.put(StoredMap.from_free("f" * 32, rng.random((256, 256)) > 0.3))


def test_listing_maps_reads_their_metadata_only(redis_server):
    """Found by the session-11 audit: GET /v1/maps on a replica fetched every listed map whole from Redis
    (and kept it in its local LRU), ~2 MB each for 4000x4000 maps. The listing now reads each entry's
    metadata line (GETRANGE) and holds nothing locally; it says what the maps' own metadata says."""
    one = RedisMapStore(redis_server.url, ttl_s=0, local_bytes=64 << 20)
    two = RedisMapStore(redis_server.url, ttl_s=0, local_bytes=64 << 20)  # another replica
    rng = np.random.default_rng(5)
    items = [StoredMap.from_free(f"{i:032x}", rng.random((600, 700)) > 0.3, resolution=0.05 if i % 2 else None,
                                 origin=(1.0, -2.0, 0.5) if i % 2 else None,
                                 costs=rng.integers(0, 255, (600, 700)).astype(np.uint8) if i == 3 else None)
             for i in range(6)]
    for item in items:
        assert one.put(item, "alice")
    two._redis.config_resetstat()
    listed = two.owned("alice", 100)
    assert sorted(m.map_id for m in listed) == [item.map_id for item in items]
    by_id = {m.map_id: m for m in listed}
    for item in items:
        m = by_id[item.map_id]
        assert (m.width, m.height, m.free_fraction, m.resolution, m.origin, m.nbytes) == \
            (item.width, item.height, item.free_fraction, item.resolution, item.origin, item.nbytes)
    assert two.local.nbytes == 0  # nothing was read into the replica's LRU
    stats = {k: v["calls"] for k, v in two._redis.info("commandstats").items()}
    assert "cmdstat_get" not in stats and stats["cmdstat_getrange"] == len(items), stats
    assert two.owned("bob", 100) == [] and len(two.owned("alice", 2)) == 2

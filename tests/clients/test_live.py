"""The SDK and the command line against a real service on 127.0.0.1 (see conftest.server)."""

from __future__ import annotations

import asyncio
import math
import uuid
from pathlib import Path

import cv2
import numpy as np
import pytest

from clients import (
    AsyncPlanner,
    GoalOccupiedError,
    InvalidMapError,
    InvalidRequestError,
    MapNotFoundError,
    NoPathError,
    Planner,
    PlanResult,
    StartOccupiedError,
    StartOutsideMapError,
    UnsupportedMediaTypeError,
    decode_png,
)
from clients.cli import main as cli_main

START, GOAL = (103, 292), (271, 178)  # the first query of AR0500SR.map.scen


def walled(gap: bool) -> np.ndarray:
    free = np.ones((40, 40), dtype=bool)
    free[: 34 if gap else 40, 20] = False
    return free


@pytest.fixture(scope="module")
def ar0500(movingai_dir: Path) -> Path:
    return movingai_dir / "AR0500SR.map"


def test_sync_flow(server: str, ar0500: Path) -> None:
    with Planner(server) as p:
        assert p.health().status == "ok" and p.ready().status == "ready"
        info = p.upload_map(ar0500)
        assert (info.width, info.height) == (320, 320) and len(info.map_id) == 32
        assert p.upload_map(ar0500.read_bytes()).map_id == info.map_id
        r = p.plan(ar0500, START, GOAL, smoothing="apf", include_grid_path=True)
        assert isinstance(r, PlanResult) and r.map_id == info.map_id
        assert r.waypoints.shape[1] == 2 and np.allclose(r.waypoints[0], START) and np.allclose(r.waypoints[-1], GOAL)
        assert r.key_nodes[0].tolist() == list(START) and r.key_nodes[-1].tolist() == list(GOAL)
        assert r.grid_path is not None and r.grid_path.shape[1] == 2
        assert r.grid_path_length == pytest.approx(425.97265472, abs=1e-3)  # the .scen's optimal length
        assert 0 < r.path_length <= r.grid_path_length + 1e-6 and r.run_time_ms > 0 and "total" in r.timings
        again = p.plan(info.map_id, START, GOAL, smoothing="apf")
        assert again.cache == "hit"  # the pool sends a map's requests to an idle worker that holds it
        assert np.allclose(again.waypoints, r.waypoints)

        batch = p.plan_batch(ar0500, [(START, GOAL), ((0, 0), GOAL), (GOAL, START)], smoothing="none")
        assert (batch.succeeded, batch.failed) == (2, 1)
        assert isinstance(batch[0], PlanResult) and isinstance(batch.errors[1], StartOccupiedError)
        assert batch[2].grid_path_length == pytest.approx(r.grid_path_length, abs=1e-3)

        png = p.render(ar0500, START, GOAL, smoothing="apf")
        image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.shape[0] >= 320
        turned = p.render(ar0500, (*START, math.pi), GOAL, smoothing="apf")  # a start pose: the drawing bends
        assert turned.startswith(b"\x89PNG") and turned != png
        occupancy = decode_png(p.map_image(info.map_id))
        assert occupancy.shape == (320, 320) and occupancy[START[1], START[0]] > 127


def test_sync_errors(server: str, ar0500: Path) -> None:
    with Planner(server) as p:
        with pytest.raises(StartOccupiedError) as info:
            p.plan(ar0500, (0, 0), GOAL)
        assert "start" in info.value.message and info.value.status == 422 and info.value.request_id
        with pytest.raises(GoalOccupiedError):
            p.plan(ar0500, START, (0, 0))
        with pytest.raises(StartOutsideMapError, match="outside"):
            p.plan(ar0500, (400, 10), GOAL)
        with pytest.raises(NoPathError):
            p.plan(walled(gap=False), (2, 2), (37, 2))
        assert p.plan(walled(gap=True), (2, 2), (37, 2)).path_length > 35
        with pytest.raises(MapNotFoundError):
            p.plan(uuid.uuid4().hex, START, GOAL)
        with pytest.raises(InvalidRequestError) as info:
            p.plan(ar0500, START, GOAL, robot_radius=-1.0)  # the range is the planner's: checked by the server
        assert info.value.status == 422
        with pytest.raises(InvalidMapError):
            p.upload_map(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
        with pytest.raises(UnsupportedMediaTypeError):
            p.upload_map(b"GIF89a not a map we read")


def test_reupload_after_the_server_forgets(server: str) -> None:
    free = walled(gap=True)
    with Planner(server) as p:
        first = p.plan(free, (2, 2), (37, 2))
        p.delete_map(first.map_id)
        with pytest.raises(MapNotFoundError):
            p.get_map(first.map_id)
        again = p.plan(free, (2, 2), (37, 2))  # the SDK uploads it again by itself
        assert again.map_id == first.map_id and p.get_map(first.map_id).width == 40


def test_async_flow(server: str, ar0500: Path) -> None:
    async def scenario() -> None:
        async with AsyncPlanner(server) as p:
            assert (await p.health()).status == "ok"
            results = await asyncio.gather(*[p.plan(ar0500, START, GOAL) for _ in range(4)])
            assert len({r.map_id for r in results}) == 1
            assert all(np.allclose(r.waypoints, results[0].waypoints) for r in results)
            batch = await p.plan_batch(results[0].map_id, [(START, GOAL), (GOAL, (0, 0))])
            assert batch.succeeded == 1 and isinstance(batch.errors[1], GoalOccupiedError)
            assert (await p.render(ar0500, START, GOAL)).startswith(b"\x89PNG")
            with pytest.raises(StartOccupiedError):
                await p.plan(ar0500, (0, 0), GOAL)
            with pytest.raises(MapNotFoundError):
                await p.plan_batch(uuid.uuid4().hex, [(START, GOAL)])

    asyncio.run(scenario())


def test_cli_plan_and_upload(server: str, ar0500: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "overlay.png"
    code = cli_main(["plan", "--url", server, str(ar0500), "--start", "103,292", "--goal", "271,178",
                     "--out", str(out), "--smoothing", "apf", "-o", "attractive_gain=1.0"])
    text = capsys.readouterr().out
    assert code == 0 and "path" in text and "planning" in text
    assert out.read_bytes().startswith(b"\x89PNG")
    assert cli_main(["upload", "--url", server, str(ar0500)]) == 0
    printed = capsys.readouterr().out.strip()
    assert len(printed) == 32
    assert cli_main(["client", "plan", "--url", server, printed, "--start", "0,0", "--goal", "271,178"]) == 2
    err = capsys.readouterr().err
    assert "start [0, 0] is on an obstacle" in err and "start_occupied" in err and "422" in err
    assert cli_main(["plan", "--url", server, str(ar0500), "--start", "1,1", "--goal", "2,2", "-o", "nope=1"]) == 2
    assert "nope" in capsys.readouterr().err


def test_cli_unreachable_server(ar0500: Path, capsys: pytest.CaptureFixture) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert cli_main(["upload", "--url", f"http://127.0.0.1:{port}", str(ar0500)]) == 1
    assert "cannot reach the server" in capsys.readouterr().err


def test_ros_map_and_world_frame_live(server: str, tmp_path: Path) -> None:
    """A ROS map (YAML + PGM on disk) uploaded by the SDK as one zip, planned on in metres."""
    gray = np.full((20, 30), 254, dtype=np.uint8)
    gray[4:, 15] = 0
    cv2.imwrite(str(tmp_path / "lab.pgm"), gray)
    (tmp_path / "lab.yaml").write_text("image: lab.pgm\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
                                       "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    with Planner(server) as p:
        info = p.upload_map(tmp_path / "lab.yaml")
        assert info.resolution == 0.5
        r = p.plan(map=tmp_path / "lab.yaml", start=(1.25, 2.25), goal=(13.75, 2.25), frame="world")
        assert r.map_id == info.map_id and r.start == (2, 15) and r.goal == (27, 15)
        assert r.path_length_m == pytest.approx(r.path_length * 0.5)
        np.testing.assert_allclose(r.waypoints_world[0], (1.25, 2.25))
        np.testing.assert_allclose(r.waypoints_world[-1], (13.75, 2.25))


def _keepout() -> np.ndarray:
    mask = np.zeros((40, 40), dtype=np.uint8)
    mask[:34, 20] = 100  # the wall of walled(gap=True), as a keep-out mask on an open map
    mask[34:, :] = 40  # the only way round the wall pays a weight
    return mask


def test_masks_cost_options_and_cost_answers(server: str, tmp_path: Path) -> None:
    """Planner.upload_map(mask=...) (array, path, bytes) gives the masked map's id; cost options go out,
    the cost answer fields come back; the cost layer image; a mask with a map_id is refused up front."""
    import planner as lib

    open_map = np.ones((40, 40), dtype=bool)
    mask_path = tmp_path / "mask.png"
    cv2.imwrite(str(mask_path), _keepout())
    expected = lib.load_map(open_map, mask=_keepout()).map_id
    with Planner(server) as p:
        ids = {p.upload_map(open_map, mask=_keepout()).map_id, p.upload_map(open_map, mask=mask_path).map_id,
               p.upload_map(open_map, mask=mask_path.read_bytes()).map_id}
        assert ids == {expected} != {p.upload_map(open_map).map_id}
        r = p.plan(expected, (5, 5), (35, 5), include_grid_path=True, cost_travel_multiplier=2.0,
                   inflation_radius=3.0, cost_scaling_factor=0.5, allow_unknown=False)
        assert not (_keepout()[r.grid_path[:, 1], r.grid_path[:, 0]] == 100).any()
        ref = lib.plan(lib.load_map(open_map, mask=_keepout()), (5, 5), (35, 5), cost_travel_multiplier=2.0,
                       inflation_radius=3.0, cost_scaling_factor=0.5)
        assert (r.path_cost, r.mean_cost, r.max_cost, r.grid_path_cost) == (
            ref.path_cost, ref.mean_cost, ref.max_cost, ref.grid_path_cost)
        layer = decode_png(p.cost_layer(expected, inflation_radius=3.0))
        assert layer.shape[:2] == (40, 40)
        with pytest.raises(InvalidRequestError):
            p.upload_map(expected, mask=_keepout())
        with pytest.raises(InvalidRequestError):
            p.plan(expected, (5, 5), (35, 5), inflation_radius="wide")

    async def flow() -> None:
        async with AsyncPlanner(server) as ap:
            info = await ap.upload_map(open_map, mask=_keepout())
            r = await ap.plan(info.map_id, (5, 5), (35, 5), cost_travel_multiplier=1.0)
            assert info.map_id == expected and r.max_cost is not None and r.path_cost >= r.path_length
            assert (await ap.cost_layer(info.map_id)).startswith(b"\x89PNG")

    asyncio.run(flow())


def test_client_cli_mask_and_cost_flags(server: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import json

    map_path, mask_path = tmp_path / "open.png", tmp_path / "mask.png"
    cv2.imwrite(str(map_path), np.full((40, 40), 255, np.uint8))
    cv2.imwrite(str(mask_path), _keepout())
    code = cli_main(["plan", "--url", server, str(map_path), "--start", "5,5", "--goal", "35,5", "--mask",
                     str(mask_path), "--inflation-radius", "3", "--cost-scaling-factor", "0.5",
                     "--cost-travel-multiplier", "2", "--allow-unknown", "false", "--json"])
    assert code == 0
    body = json.loads(capsys.readouterr().out)
    assert body["max_cost"] > 0 and body["path_cost"] > body["path_length"]
    code = cli_main(["plan", "--url", server, str(map_path), "--start", "5,5", "--goal", "35,5", "--mask",
                     str(mask_path), "--cost-travel-multiplier", "2"])
    out = capsys.readouterr().out
    assert code == 0 and "path cost" in out and "min clearance" in out
    assert cli_main(["plan", "--url", server, str(map_path), "--start", "5,5", "--goal", "35,5",
                     "--mask", str(tmp_path / "missing.png")]) == 2
    assert "mask" in capsys.readouterr().err

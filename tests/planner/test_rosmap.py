"""ROS map_server maps (YAML + PGM made here), world coordinates, and goal tolerance."""

import io
import zipfile

import cv2
import numpy as np
import pytest

import planner
from planner.rosmap import parse_map_yaml


def pgm(gray: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".pgm", gray)
    assert ok
    return buf.tobytes()


# 10 x 6 cells of 0.5 m; a wall at column 5 except its top row; one grey (unknown) cell
GRAY = np.full((6, 10), 254, dtype=np.uint8)
GRAY[1:, 5] = 0
GRAY[0, 9] = 205  # p = 0.196..0.65: unknown
YAML = b"""image: room.pgm
resolution: 0.5
origin: [-1.0, 2.0, 0.0]  # lower-left corner in metres
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
"""


@pytest.fixture()
def ros_dir(tmp_path):
    (tmp_path / "room.pgm").write_bytes(pgm(GRAY))
    (tmp_path / "room.yaml").write_bytes(YAML)
    return tmp_path


def test_parse_yaml_subset():
    meta = parse_map_yaml(YAML.decode())
    assert meta == {"image": "room.pgm", "resolution": 0.5, "origin": [-1.0, 2.0, 0.0], "negate": 0,
                    "occupied_thresh": 0.65, "free_thresh": 0.196}


def test_load_from_files_bytes_and_zip(ros_dir):
    a = planner.load_map(ros_dir / "room.yaml")
    b = planner.load_ros_map(YAML, pgm(GRAY))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("maps/room.yaml", YAML)
        z.writestr("maps/room.pgm", pgm(GRAY))
    c = planner.load_map(buf.getvalue())
    for g in (a, b, c):
        assert g.resolution == 0.5 and g.origin == (-1.0, 2.0, 0.0)
        assert g.free[0, 0] and not g.free[3, 5] and not g.free[0, 9]  # unknown is blocked by default
        assert g.map_id == a.map_id
    assert planner.load_ros_map(YAML, pgm(GRAY), allow_unknown=True).free[0, 9]
    # the same cells without a resolution are a different map (no world frame)
    assert planner.load_map(a.free).map_id != a.map_id


def test_negate_and_thresholds():
    negated = YAML.replace(b"negate: 0", b"negate: 1")
    g = planner.load_ros_map(negated, pgm(GRAY))
    assert not g.free[0, 0] and g.free[3, 5]  # white is occupied, black free
    strict = YAML.replace(b"free_thresh: 0.196", b"free_thresh: 0.001")
    assert not planner.load_ros_map(strict, pgm(GRAY)).free[0, 0]  # 254 -> p = 0.0039: now unknown


@pytest.mark.parametrize("yaml, field", [
    (YAML.replace(b"resolution: 0.5\n", b""), "resolution"),
    (YAML.replace(b"resolution: 0.5", b"resolution: -1"), "resolution"),
    (YAML.replace(b"origin: [-1.0, 2.0, 0.0]", b"origin: [1, 2]"), "origin"),
    (YAML.replace(b"negate: 0", b"negate: 2"), "negate"),
    (YAML + b"mode: raw\n", "mode"),
    (YAML.replace(b"free_thresh: 0.196", b"free_thresh: 0.9"), "free_thresh"),
    (b"just text\n", None),
])
def test_bad_yaml(yaml, field):
    with pytest.raises(planner.InvalidMapError) as info:
        planner.load_ros_map(yaml, pgm(GRAY))
    if field:
        assert info.value.details.get("field") == field and field in str(info.value)


def test_world_round_trip(ros_dir):
    g = planner.load_map(ros_dir / "room.yaml")
    cells = np.array([[0, 0], [9, 5], [3, 2]])
    world = g.cell_to_world(cells)
    # cell (0, 0) is the top-left: its centre is 0.25 m right of the origin and 5.5 cells up
    np.testing.assert_allclose(world[0], [-1.0 + 0.25, 2.0 + 5.5 * 0.5])
    np.testing.assert_allclose(world[1], [-1.0 + 9.5 * 0.5, 2.0 + 0.25])
    np.testing.assert_allclose(g.world_to_cell(world), cells, atol=1e-12)
    turned = planner.Grid.from_free(g.free, resolution=0.5, origin=(1.0, 1.0, np.pi / 2))
    np.testing.assert_allclose(turned.world_to_cell(turned.cell_to_world(cells)), cells, atol=1e-9)
    np.testing.assert_allclose(turned.cell_to_world([[0, 5]]), [[1.0 - 0.25, 1.0 + 0.25]])


def test_plan_in_metres(ros_dir):
    g = planner.load_map(ros_dir / "room.yaml")
    start_m, goal_m = g.cell_to_world([[1, 4], [8, 4]])
    r = planner.plan(g, start_m, goal_m, frame="world")
    px = planner.plan(g, (1, 4), (8, 4))
    assert r.start == (1, 4) and r.goal == (8, 4)
    assert r.path_length_m == pytest.approx(px.path_length * 0.5)
    assert r.grid_path_length_m == pytest.approx(px.grid_path_length * 0.5)
    np.testing.assert_allclose(r.waypoints_world[0], start_m)
    np.testing.assert_allclose(r.waypoints_world[-1], goal_m)
    np.testing.assert_allclose(r.waypoints_world, g.cell_to_world(r.waypoints))
    # the gap is in the top row: a 0.5 m robot (1 cell) cannot pass next to the map edge
    with pytest.raises(planner.NoPathError):
        planner.plan(g, start_m, goal_m, frame="world", robot_radius=0.5)
    assert r.options.frame == "world"


def test_world_frame_needs_resolution():
    g = planner.load_map(np.ones((4, 4), dtype=bool))
    with pytest.raises(planner.InvalidArgumentError, match="resolution"):
        planner.plan(g, (0, 0), (1, 1), frame="world")
    assert g.resolution is None and planner.plan(g, (0, 0), (3, 3)).path_length_m is None


def test_goal_tolerance():
    free = np.ones((12, 12), dtype=bool)
    free[4:9, 4:9] = False      # a block; its centre (6, 6) is not free
    free[0:3, 10] = False       # an enclosed pocket at the top right
    free[2, 10:] = False
    g = planner.load_map(free)
    with pytest.raises(planner.GoalOccupiedError):
        planner.plan(g, (0, 0), (6, 6))
    with pytest.raises(planner.GoalOccupiedError):
        planner.plan(g, (0, 0), (6, 6), goal_tolerance=1.5)  # nothing free within 1.5 cells
    r = planner.plan(g, (0, 0), (6, 6), goal_tolerance=3.0)
    assert r.goal_adjusted and r.requested_goal == (6, 6) and r.goal == (6, 3)
    assert r.waypoints[-1].tolist() == [6.0, 3.0]
    # a free but unreachable goal (inside the pocket) moves to the nearest reachable cell
    r = planner.plan(g, (0, 0), (11, 0), goal_tolerance=3.0)
    assert r.goal_adjusted and r.goal == (9, 0)
    # a reachable goal is left alone
    r = planner.plan(g, (0, 0), (11, 11), goal_tolerance=3.0)
    assert not r.goal_adjusted and r.goal == (11, 11)
    with pytest.raises(planner.NoPathError):
        planner.plan(g, (0, 0), (11, 0))

"""Draw the page's bundled example maps (deterministic: every run writes the same files).

    python service/web/examples/make_examples.py

Writes ``rooms.png`` (an office floor: rooms off a corridor, doors in the walls), ``maze.png`` (a perfect maze
on a 10-cell pitch, from a seeded depth-first carve) and ``warehouse.map`` (shelf rows in the Moving AI text
format), and ``examples.json``: the manifest the page lists, with a suggested start and goal per map. Points
are ``[x, y]`` = (column, row), origin top-left; images are white = free, black = blocked.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent


def rooms() -> np.ndarray:
    """240 x 160: two rows of rooms on both sides of a horizontal corridor, a door per room."""
    free = np.ones((160, 240), dtype=bool)
    free[:3, :] = free[-3:, :] = False
    free[:, :3] = free[:, -3:] = False
    free[62:65, :] = free[96:99, :] = False          # corridor walls (corridor rows 65..95)
    for x in (60, 120, 180):                          # walls between rooms
        free[:62, x:x + 3] = False
        free[99:, x:x + 3] = False
    for x0 in (3, 63, 123, 183):                      # one door per room into the corridor
        free[62:65, x0 + 20:x0 + 34] = True
        free[96:99, x0 + 24:x0 + 38] = True
    free[20:40, 85:100] = False                       # furniture
    free[115:140, 140:165] = False
    cv2.circle(free.view(np.uint8), (30, 125), 10, 0, -1)
    return free


def maze(cells_x: int = 19, cells_y: int = 13, pitch: int = 10, seed: int = 8) -> np.ndarray:
    """A perfect maze: corridors 7 cells wide, walls 3 cells thick."""
    rng = random.Random(seed)
    wall = 3
    free = np.zeros((cells_y * pitch + wall, cells_x * pitch + wall), dtype=bool)

    def open_cell(cx: int, cy: int) -> None:
        free[cy * pitch + wall:(cy + 1) * pitch, cx * pitch + wall:(cx + 1) * pitch] = True

    seen = {(0, 0)}
    stack = [(0, 0)]
    open_cell(0, 0)
    while stack:
        cx, cy = stack[-1]
        nbrs = [(cx + dx, cy + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= cx + dx < cells_x and 0 <= cy + dy < cells_y and (cx + dx, cy + dy) not in seen]
        if not nbrs:
            stack.pop()
            continue
        nx, ny = rng.choice(nbrs)
        open_cell(nx, ny)
        # knock down the wall between (cx, cy) and (nx, ny)
        x0, x1 = sorted((cx, nx))
        y0, y1 = sorted((cy, ny))
        free[y0 * pitch + wall:(y1 + 1) * pitch, x0 * pitch + wall:(x1 + 1) * pitch] = True
        seen.add((nx, ny))
        stack.append((nx, ny))
    return free


def warehouse() -> np.ndarray:
    """128 x 96: rows of shelves with cross aisles."""
    free = np.ones((96, 128), dtype=bool)
    for y in range(14, 84, 12):
        for x in range(12, 116, 36):
            free[y:y + 5, x:x + 28] = False
    free[40:56, 60:68] = False  # a pillar block
    return free


def movingai(free: np.ndarray) -> str:
    h, w = free.shape
    rows = ["".join("." if f else "@" for f in row) for row in free]
    return f"type octile\nheight {h}\nwidth {w}\nmap\n" + "\n".join(rows) + "\n"


def main() -> None:
    def png(name: str, free: np.ndarray) -> None:
        cv2.imwrite(str(HERE / name), np.where(free, 255, 0).astype(np.uint8), [cv2.IMWRITE_PNG_COMPRESSION, 9])

    png("rooms.png", rooms())
    m = maze()
    png("maze.png", m)
    (HERE / "warehouse.map").write_text(movingai(warehouse()))
    h, w = m.shape
    manifest = [
        {"name": "rooms", "file": "rooms.png", "title": "Rooms, 240 × 160", "start": [20, 20],
         "goal": [220, 140]},
        {"name": "maze", "file": "maze.png", "title": f"Maze, {w} × {h}", "start": [7, 7],
         "goal": [w - 8, h - 8]},
        {"name": "warehouse", "file": "warehouse.map", "title": "Warehouse, 128 × 96 (.map)",
         "start": [4, 4], "goal": [122, 90]},
    ]
    (HERE / "examples.json").write_text(json.dumps(manifest, indent=2, ensure_ascii=False) + "\n",
                                        encoding="utf-8")


if __name__ == "__main__":
    main()

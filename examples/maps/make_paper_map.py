"""Draw the paper-like test environment: a 400 x 400 binary image with black geometric obstacles.

    python examples/maps/make_paper_map.py [--out examples/maps/paper.png]

The paper plans from ``[25, 25]`` to six goals on a ~400 x 400 image of black rectangles, circles and
triangles on white. Its exact image is not published, so this script draws one of the same kind: hand-placed
shapes (no randomness, so every run writes the same pixels) that leave the start and the six goals free and
reachable, with obstacles between the start and every goal so that each query has to go around something.
Coordinates are ``[x, y]`` = (column, row), origin top-left.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

SIZE = 400
START = (25, 25)
GOALS = ((180, 280), (280, 340), (250, 340), (330, 250), (270, 310), (320, 170))
OUT = Path(__file__).resolve().parent / "paper.png"

# (x0, y0, x1, y1), inclusive corners
RECTANGLES = (
    (60, 40, 95, 130),
    (130, 70, 230, 100),
    (40, 170, 140, 200),
    (250, 30, 285, 140),
    (170, 150, 215, 240),
    (300, 200, 370, 225),
    (95, 300, 150, 370),
    (210, 355, 310, 375),
)
# (centre x, centre y, radius)
CIRCLES = (
    (340, 90, 30),
    (120, 250, 28),
    (250, 260, 26),
    (330, 310, 22),
    (210, 315, 15),
)
# three vertices each
TRIANGLES = (
    ((20, 250), (80, 250), (50, 330)),
    ((140, 130), (160, 150), (110, 150)),
    ((290, 160), (350, 160), (320, 120)),
    ((230, 280), (290, 280), (260, 300)),
    ((340, 340), (390, 390), (340, 390)),
)


def draw() -> np.ndarray:
    """The map as a grey ``uint8`` image: 255 free, 0 blocked. Drawn without anti-aliasing, so it is binary."""
    img = np.full((SIZE, SIZE), 255, np.uint8)
    for x0, y0, x1, y1 in RECTANGLES:
        cv2.rectangle(img, (x0, y0), (x1, y1), 0, thickness=-1, lineType=cv2.LINE_8)
    for cx, cy, r in CIRCLES:
        cv2.circle(img, (cx, cy), r, 0, thickness=-1, lineType=cv2.LINE_8)
    for tri in TRIANGLES:
        cv2.fillPoly(img, [np.array(tri, np.int32)], 0, lineType=cv2.LINE_8)
    return img


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    # 1-bit PNG would be smaller, but OpenCV writes 8-bit grey; compression level 9 keeps it a few KB
    if not cv2.imwrite(str(args.out), draw(), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise SystemExit(f"could not write {args.out}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

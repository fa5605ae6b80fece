"""The interactive page (``GET /``): its assets and examples over HTTP, then end to end in headless Chromium.

The browser tests drive Debian's ``/usr/bin/chromium`` with Playwright for Python (Playwright's own browser
download is not used); they are skipped only when that binary or the ``playwright`` package is missing.
"""

from __future__ import annotations

import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urljoin

import httpx
import pytest
from service_testlib import png, wall_map

import planner
from clients import models

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--no-first-run", "--disable-quic", "--disable-sync"]
EXAMPLES = Path(__file__).resolve().parents[2] / "service" / "web" / "examples"
# wall_map(64): a vertical wall at x = 32 from the top down to y = 57, a gap below it
START, GOAL, IN_WALL = (8, 8), (56, 8), (32, 20)


# ---- over HTTP -------------------------------------------------------------------------------------------


def test_page_and_assets_are_local(server: str) -> None:
    with httpx.Client(base_url=server, timeout=10) as c:
        r = c.get("/")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        html = r.text
        urls = re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)["']""", html)
        assert "ui/static/app.js" in urls and "ui/static/app.css" in urls
        for url in urls:
            assert not re.match(r"^(https?:)?//", url), url  # no CDN: everything from the service itself
            if url.startswith("data:"):
                continue
            assert not url.startswith("/"), f"{url}: relative URLs keep the page working behind a path prefix"
            asset = c.get(urljoin(server + "/", url))
            assert asset.status_code == 200 and asset.content, url
        js = c.get("/ui/static/app.js").text
        assert not re.search(r"https?://", js)
        assert c.get("/ui/static/app.js").headers["content-type"].startswith("text/javascript")
        missing = c.get("/ui/static/secret.py")
        assert missing.status_code == 404 and missing.json()["error"]["code"] == "not_found"


def test_examples_are_listed_and_plan(server: str) -> None:
    with httpx.Client(base_url=server, timeout=20) as c:
        listed = c.get("/ui/examples").json()
        assert len(listed) >= 2
        for entry in listed:
            data = c.get("/" + entry["url"]).content
            assert 0 < len(data) < 100_000, entry["name"]
            r = c.post("/v1/maps", files={"file": (entry["name"], data)})
            assert r.status_code in (200, 201), r.text
            r = c.post("/v1/plan", json={"map_id": r.json()["map_id"], "start": entry["start"],
                                         "goal": entry["goal"]})
            assert r.status_code == 200, (entry["name"], r.text)
        r = c.get("/ui/examples/nope")
        assert r.status_code == 404 and "nope" in r.json()["error"]["message"]


def test_defaults_are_the_planners(server: str) -> None:
    with httpx.Client(base_url=server, timeout=10) as c:
        defaults = c.get("/ui/defaults").json()
    assert defaults["heuristic"] == planner.PlanOptions().heuristic
    assert defaults["influence_distance"] == planner.PlanOptions().influence_distance
    assert set(defaults) <= set(models.PlanOptions.model_fields)  # only what the API takes


def test_example_files_are_small() -> None:
    files = [p for p in EXAMPLES.iterdir() if p.suffix in (".png", ".map")]
    assert len(files) >= 2
    for path in files:
        assert path.stat().st_size < 100_000, path


# ---- in the browser --------------------------------------------------------------------------------------

try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - CI installs it with the test extra
    sync_playwright = None

needs_browser = pytest.mark.skipif(
    sync_playwright is None or not CHROMIUM.exists(),
    reason=("browser test skipped: " + ("the playwright package is not installed (pip install playwright)"
            if sync_playwright is None else f"{CHROMIUM} is missing (apt-get install chromium)")))


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Headless Chromium with a fresh profile directory, closed (and the profile removed) at the end."""
    profile = tempfile.mkdtemp(prefix="fusion-page-chromium-")
    try:
        with sync_playwright() as p:
            context = p.chromium.launch_persistent_context(profile, executable_path=str(CHROMIUM), headless=True,
                                                           args=ARGS, viewport={"width": 1280, "height": 860})
            try:
                yield context
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def page(browser: Any, server: str) -> Iterator[Any]:
    page = browser.new_page()
    page.set_default_timeout(20_000)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(server + "/")
    # the page loads the first example by itself; wait for it, so it cannot replace the upload below
    page.wait_for_function("document.body.dataset.phase === 'ready'")
    yield page
    page.close()
    assert not errors, errors


def upload(page: Any, tmp_path: Path) -> None:
    path = tmp_path / "wall.png"
    path.write_bytes(png(wall_map(64)))
    page.set_input_files("#upload", str(path))
    page.wait_for_function("document.body.dataset.phase === 'ready' && "
                           "document.getElementById('status').textContent.startsWith('Uploaded')")
    assert page.inner_text("#map-info").startswith("64 × 64 cells")


def click_cell(page: Any, cell: tuple[int, int], frac: float = 0.5) -> None:
    """Click inside cell (x, y) of the map, ``frac`` of the way across it (in CSS pixels of the canvas)."""
    box = page.evaluate("""() => {
        const c = document.getElementById('map'), r = c.getBoundingClientRect(), s = Number(c.dataset.scale);
        return {left: r.left + c.clientLeft, top: r.top + c.clientTop,
                kx: s * c.clientWidth / c.width, ky: s * c.clientHeight / c.height};
    }""")
    page.mouse.click(box["left"] + (cell[0] + frac) * box["kx"], box["top"] + (cell[1] + frac) * box["ky"])


def count_pixels(page: Any, rgb: tuple[int, int, int], tol: int = 30) -> int:
    return page.evaluate("""([r, g, b, tol]) => {
        const c = document.getElementById('map');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4)
            if (Math.abs(d[i] - r) <= tol && Math.abs(d[i + 1] - g) <= tol && Math.abs(d[i + 2] - b) <= tol) n++;
        return n;
    }""", [*rgb, tol])


GREEN, BLUE, ORANGE = (0x14, 0xAA, 0x3C), (0x3C, 0xA0, 0xE6), (0xF0, 0x78, 0x28)


@needs_browser
def test_upload_click_plan_and_draw(page: Any, server: str, tmp_path: Path) -> None:
    upload(page, tmp_path)
    assert count_pixels(page, GREEN) == 0
    # near the far corner of the cells: the click must floor to the cell, not round to the next one
    click_cell(page, START, frac=0.9)
    click_cell(page, GOAL, frac=0.1)
    assert [page.input_value(s) for s in ("#start-x", "#start-y", "#goal-x", "#goal-y")] == \
        [str(v) for v in (*START, *GOAL)]
    page.fill("#opt-robot_radius", "1.5")
    page.select_option("#opt-heuristic", "octile")
    page.get_by_role("button", name="Plan").press("Enter")  # keyboard-usable
    page.wait_for_function("document.body.dataset.phase === 'done'")

    with httpx.Client(base_url=server, timeout=20) as c:
        map_id = c.post("/v1/maps", files={"file": ("wall.png", png(wall_map(64)))}).json()["map_id"]
        want = c.post("/v1/plan", json={"map_id": map_id, "start": START, "goal": GOAL,
                                        "options": {"robot_radius": 1.5, "heuristic": "octile"}}).json()
    panel = page.locator("#result")
    for field in ("path_length", "grid_path_length", "key_path_length"):
        assert panel.locator(f'td[data-field="{field}"]').inner_text() == f"{want[field]:.2f}", field
    assert panel.locator('td[data-field="expansions"]').inner_text() == str(want["expansions"])
    assert panel.locator('td[data-field="cache"]').inner_text() in ("hit", "miss")
    for stage in ("astar", "keynodes", "smoothing", "total"):
        assert re.fullmatch(r"\d+\.\d{3}", panel.locator(f'td[data-timing="{stage}"]').inner_text()), stage
    # the path goes down to the gap under the wall and back up: well over 100 cells, drawn several px wide
    assert count_pixels(page, GREEN) > 500
    assert count_pixels(page, BLUE) > 50 and count_pixels(page, ORANGE) > 50
    assert page.is_hidden("#error")

    shot = tmp_path / "page.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000
    print(f"screenshot: {shot}")


@needs_browser
def test_api_error_is_a_readable_message(page: Any, tmp_path: Path) -> None:
    upload(page, tmp_path)
    click_cell(page, START)
    click_cell(page, IN_WALL)
    page.click("#plan")
    page.wait_for_function("document.body.dataset.phase === 'error'")
    text = page.inner_text("#error")
    assert "goal_occupied" in text and "Goal occupied" in text and "[32, 20]" in text, text
    assert "{" not in text and '"error"' not in text, text  # a message, not raw JSON
    assert page.is_hidden("#result-body")
    assert count_pixels(page, GREEN) == 0
    # a value the planner refuses comes back as the validation message
    click_cell(page, START)
    click_cell(page, GOAL)
    page.fill("#opt-max_turn_deg", "500")
    page.click("#plan")
    page.wait_for_function("document.body.dataset.phase === 'error'")
    text = page.inner_text("#error")
    assert "validation_error" in text and "max_turn_deg" in text, text


@needs_browser
def test_points_by_keyboard(page: Any, tmp_path: Path) -> None:
    upload(page, tmp_path)
    page.focus("#map")
    page.keyboard.press("Shift+ArrowLeft")  # the cursor starts at the centre (32, 32), in the wall
    page.keyboard.press("Enter")
    for key in ("Shift+ArrowRight", "Shift+ArrowRight", "ArrowUp", "Space"):
        page.keyboard.press(key)
    assert [page.input_value(s) for s in ("#start-x", "#start-y", "#goal-x", "#goal-y")] == \
        ["22", "32", "42", "31"]
    page.keyboard.press("Tab")
    page.fill("#goal-x", "56")
    page.fill("#goal-y", "8")
    page.keyboard.press("Enter")  # Enter in a field submits the form: plans
    page.wait_for_function("['done', 'error'].includes(document.body.dataset.phase)")
    assert page.is_hidden("#error"), page.inner_text("#error")
    assert float(page.locator('td[data-field="path_length"]').inner_text()) > 30


def _changed_pixels(page: Any) -> int:
    """Canvas pixels that differ from the snapshot taken by _snapshot."""
    return page.evaluate("""() => {
        const c = document.getElementById('map');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data, b = window.__base;
        let n = 0;
        for (let i = 0; i < d.length; i += 4)
            if (d[i] !== b[i] || d[i + 1] !== b[i + 1] || d[i + 2] !== b[i + 2]) n++;
        return n;
    }""")


def _snapshot(page: Any) -> None:
    page.evaluate("""() => { const c = document.getElementById('map');
        window.__base = c.getContext('2d').getImageData(0, 0, c.width, c.height).data.slice(); }""")


@needs_browser
def test_cost_layer_toggle_shows_the_costs_under_the_path(page: Any, tmp_path: Path) -> None:
    """The toggle draws GET v1/maps/{id}/costs.png for the preparing options over the map: exactly the cells
    with a non-zero cost change (the inflation around the wall and the map's edge), off again restores the
    map; with a travel multiplier the plan is drawn over the layer and the panel shows the path's costs."""
    upload(page, tmp_path)
    _snapshot(page)
    page.fill("#opt-inflation_radius", "6")
    page.fill("#opt-robot_radius", "1")
    page.check("#show-costs")
    page.wait_for_function("document.body.dataset.costs === 'shown'")
    scale = float(page.evaluate("document.getElementById('map').dataset.scale"))
    costs = planner.Grid.from_free(wall_map(64)).prepare(robot_radius=1.0, inflation_radius=6.0).cost_grid
    free_costed = int(((costs > 0) & wall_map(64)).sum())  # blocked cells are black under any colour
    changed = _changed_pixels(page)
    assert 0.85 * free_costed * scale**2 <= changed <= 1.15 * costs.size * scale**2, (changed, free_costed, scale)
    assert count_pixels(page, (255, 40, 60), tol=60) > 0  # next to the wall: red (high cost)
    page.uncheck("#show-costs")
    page.wait_for_function("document.body.dataset.costs === 'hidden'")
    assert _changed_pixels(page) == 0
    page.check("#show-costs")
    page.wait_for_function("document.body.dataset.costs === 'shown'")
    assert _changed_pixels(page) == changed  # the same layer (cached by its options)
    for sel, value in zip(("#start-x", "#start-y", "#goal-x", "#goal-y"), (*START, *GOAL)):
        page.fill(sel, str(value))  # typed: the costmap fieldset may have scrolled the canvas away
    page.fill("#opt-cost_travel_multiplier", "2")
    page.click("#plan")
    page.wait_for_function("['done', 'error'].includes(document.body.dataset.phase)")
    assert page.is_hidden("#error"), page.inner_text("#error")
    assert page.evaluate("document.body.dataset.costs") == "shown"
    assert count_pixels(page, GREEN) > 500  # the path over the layer
    panel = page.locator("#result")
    assert float(panel.locator('td[data-field="path_cost"]').inner_text()) > \
        float(panel.locator('td[data-field="path_length"]').inner_text())
    assert float(panel.locator('td[data-field="max_cost"]').inner_text()) > 0

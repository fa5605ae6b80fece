"""The page's screenshot for docs/page.md (docs/figures/page.png), taken from the real page.

    python -m bench.page_figure [--out docs/figures/page.png]

Starts ``fusion-planner serve`` on 127.0.0.1 (2 workers), opens ``/`` in Debian's headless chromium
(Playwright, the test extra), lets the page load its first example ("rooms") with its suggested start and
goal, plans it with robot_radius 2 on a costmap (inflation_radius 6 px, cost_travel_multiplier 2) with the
cost layer shown, and saves a full-page screenshot. Stops the server and the browser by itself.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from bench._report import ROOT

CHROMIUM = Path("/usr/bin/chromium")


def shoot(out: Path) -> Path:
    from playwright.sync_api import sync_playwright

    from tests.servers import run_server

    logs = Path(tempfile.mkdtemp(prefix="fusion-page-figure-"))
    profile = tempfile.mkdtemp(prefix="fusion-page-chromium-")
    try:
        with run_server(logs) as (url, _), sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                profile, executable_path=str(CHROMIUM), headless=True,
                args=["--no-sandbox", "--disable-gpu", "--no-first-run"], viewport={"width": 1280, "height": 860})
            try:
                page = context.new_page()
                page.set_default_timeout(30_000)
                page.goto(url + "/")
                page.wait_for_function("document.body.dataset.phase === 'ready'")
                for option, value in (("robot_radius", "2"), ("inflation_radius", "6"),
                                      ("cost_travel_multiplier", "2")):
                    page.fill(f"#opt-{option}", value)
                page.check("#show-costs")
                page.click("#plan")
                page.wait_for_function("document.body.dataset.phase === 'done'")
                out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(out), full_page=True)
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
        shutil.rmtree(logs, ignore_errors=True)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "page.png")
    args = parser.parse_args(argv)
    if not CHROMIUM.exists():
        sys.exit(f"{CHROMIUM} is missing (apt-get install chromium)")
    print(f"wrote {shoot(args.out)}")


if __name__ == "__main__":
    main()

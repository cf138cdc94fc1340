"""Regenerate the screenshots in docs/html-report.md from an HTML report, in headless
Chromium (the system's: Debian `apt-get install chromium`; playwright drives it).

    python docs/screenshots.py reports/pandaset_002/html

Writes docs/images/report-index.png (the index's top: the sortable comparison table),
report-run-set.png (the first rendered run set's scan renders, with their legend) and
report-viewer.png (that run set's first 3D viewer, prediction layer)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

IMAGES = Path(__file__).parent / "images"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader"]


def chromium() -> str:
    found = next((p for p in map(shutil.which, ("chromium", "chromium-browser")) if p), None)
    if found is None:
        sys.exit("docs/screenshots.py: no Chromium found (Debian: apt-get install chromium)")
    return found


def main(report: Path) -> None:
    from playwright.sync_api import sync_playwright

    viewers = sorted(report.glob("run-set-*-viewer-first.html"))
    if not (report / "index.html").is_file() or not viewers:
        sys.exit(f"{report}: not an HTML report with scan renders (harness report --html --root)")
    run_set = report / viewers[0].name.replace("-viewer-first", "")
    IMAGES.mkdir(exist_ok=True)
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium(), args=ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.goto((report / "index.html").resolve().as_uri())
        page.screenshot(path=IMAGES / "report-index.png")
        page.goto(run_set.resolve().as_uri())
        page.locator("h3").first.scroll_into_view_if_needed()
        page.evaluate("document.querySelector('h3').scrollIntoView()")
        page.screenshot(path=IMAGES / "report-run-set.png")
        page.goto(viewers[0].resolve().as_uri())
        page.wait_for_selector('#viewer[data-ready="truth"]', timeout=60000)
        page.click('button[data-layer="errors"]')
        page.wait_for_selector('#viewer[data-ready="errors"]', timeout=60000)
        page.click('button[data-layer="prediction"]')
        page.wait_for_selector('#viewer[data-ready="prediction"]', timeout=60000)
        page.screenshot(path=IMAGES / "report-viewer.png")
        browser.close()
    print(f"wrote report-index.png, report-run-set.png, report-viewer.png to {IMAGES}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(Path(sys.argv[1]))

"""Screenshot of the GUI on the simulated rig at 1280x720 (for docs/gui-screenshot.png).

Starts the server (simulated rig, 1280x720 cameras at 10 frames/s) and one headless
Debian ``chromium`` at 1440x860, waits until the fused pane has its stereo plane and the
camera panes their UIQM, then takes the screenshot at the moment of the highest sonar
CNR within 25 s (the phantom turns; facing the sonar its echo is clearest). Prints the
server's stage times.

``python benchmarks/gui_screenshot.py OUT.png``
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    from playwright.sync_api import sync_playwright
    from tests.app.conftest import CHROMIUM_ARGS, start_server

    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    out = sys.argv[1]
    running, server, thread = start_server(Path(tempfile.mkdtemp()), camera_size=(1280, 720),
                                           fps=10)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path="/usr/bin/chromium",
                                         args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1440, "height": 860})
            page.goto(running.page_url)
            page.wait_for_selector("#link.ok", timeout=30000)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                fused = page.locator('.pane[data-pane="fused"] [data-figs]').inner_text()
                cam = page.locator('.pane[data-pane="camera1"] [data-figs]').inner_text()
                if "stereo plane" in fused and "UIQM" in cam:
                    break
                time.sleep(0.5)
            best = -1.0
            end = time.monotonic() + 25
            while time.monotonic() < end and best <= 3.0:
                c = (running.engine.metrics.get("sonar") or {}).get("cnr") or 0.0
                if c > best:
                    best = c
                    time.sleep(0.6)  # the page shows that frame
                    page.screenshot(path=out)
                time.sleep(0.5)
            print(f"{out}: sonar CNR {best}")
            print("stage ms:", running.engine.status()["stage_ms"])
            browser.close()
    finally:
        server.should_exit = True
        thread.join(timeout=15)


if __name__ == "__main__":
    main()

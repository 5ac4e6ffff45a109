"""The view in a real browser: headless Chromium loads the page from the running server.

Needs Debian's ``chromium`` (``.ci/run`` installs it) and the ``playwright``
Python package (driving the system Chromium; no browser download). Without
them the test is skipped with the reason, never passed. Set
``FORCECTL_VIEW_SCREENSHOT=docs/img/live-view.png`` to keep the screenshot.
"""

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from view_helpers import free_port, write_session

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
if CHROMIUM is None:
    pytest.skip(
        "no Chromium on this machine (apt-get install chromium): the browser test of the view did not run",
        allow_module_level=True,
    )
pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
pytest.importorskip("viser")

from playwright.sync_api import sync_playwright  # noqa: E402

from forcectl.io import read_recording  # noqa: E402
from forcectl.view.app import SessionView  # noqa: E402
from forcectl.view.records import Timeline  # noqa: E402
from forcectl.view.replay import Replay  # noqa: E402

# Chromium renders with software WebGL and the test waits fixed times for it: alone in a parallel run
pytestmark = pytest.mark.serial

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
HIDE_NOTIFICATIONS = """() => {
  const style = document.createElement('style');
  style.textContent = '.mantine-Notification-root, .mantine-Notifications-root { display: none !important; }';
  document.head.appendChild(style);
}"""
PANEL_VALUE = """(label) => {
  const exact = e => e.textContent.trim() === label;
  const leaves = [...document.querySelectorAll('*')].filter(e => exact(e) && ![...e.children].some(exact));
  for (const leaf of leaves) {
    let p = leaf;
    for (let k = 0; k < 6 && p; k++) {
      p = p.parentElement;
      const input = p && p.querySelector('input');
      if (input) return input.value;
    }
  }
  return null;
}"""


def _screenshot(cdp, path):
    """A screenshot through the DevTools protocol (playwright's own waits for web fonts the offline page never gets)."""
    import base64

    data = cdp.send("Page.captureScreenshot", {"format": "png"})["data"]
    Path(path).write_bytes(base64.b64decode(data))


def _scene_pixels(path, panel_px):
    """The 3D area of a screenshot (left of the panel) as an RGB array."""
    with Image.open(path) as im:
        arr = np.asarray(im.convert("RGB"), dtype=np.int16)
    return arr[:, : arr.shape[1] - panel_px]


def _changed(a, b):
    return int(np.count_nonzero(np.abs(a - b).sum(axis=2) > 30))


@pytest.fixture
def served(tmp_path, phantom):
    rec = read_recording(write_session(tmp_path / "s.mcap", phantom))
    tl = Timeline(rec.ticks)
    view = SessionView(phantom, rec.metadata, port=free_port())
    replay = Replay(view, tl, playing=False)
    yield view, replay, tl
    replay.close()
    view.close()


def test_page_shows_scene_tool_and_panel(served, tmp_path):
    view, replay, tl = served
    t_show = 1.234
    replay.seek(t_show)
    view.render()
    i = tl.index_at(t_show)
    expected_sigma = f"{tl.sigma[i]:.3f}"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS, timeout=60_000)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 860})
            page.goto(view.url, timeout=60_000)
            page.wait_for_selector("canvas", timeout=60_000)
            page.evaluate(HIDE_NOTIFICATIONS)
            assert view.wait_for_client(30.0)
            page.wait_for_function(f"() => ({PANEL_VALUE})('sigma') === '{expected_sigma}'", timeout=60_000)
            time.sleep(3.0)  # meshes uploaded and drawn (software WebGL)
            full = tmp_path / "view.png"
            cdp = page.context.new_cdp_session(page)
            _screenshot(cdp, full)
            values = {
                k: page.evaluate(PANEL_VALUE, k)
                for k in ("t [s]", "sigma", "regime", "operating structure", "|F_T| [N]")
            }
            # the structures: hiding them (server side) must change the 3D area
            for h in view._meshes.values():
                h.visible = False
            time.sleep(2.0)
            no_anatomy = tmp_path / "no_anatomy.png"
            _screenshot(cdp, no_anatomy)
            for h in view._meshes.values():
                h.visible = True
            for h in (view._burr, view._shaft, view._arrows):
                h.visible = False
            time.sleep(2.0)
            no_tool = tmp_path / "no_tool.png"
            _screenshot(cdp, no_tool)
            for h in (view._burr, view._shaft, view._arrows):
                h.visible = True
        finally:
            browser.close()
    keep = os.environ.get("FORCECTL_VIEW_SCREENSHOT")
    if keep:
        Path(keep).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(full, keep)
    panel_px = 400
    scene = _scene_pixels(full, panel_px)
    grey = scene.mean(axis=2)
    assert grey.std() > 5 and np.count_nonzero(np.abs(grey - np.median(grey)) > 20) > 5000, "blank 3D view"
    assert _changed(scene, _scene_pixels(no_anatomy, panel_px)) > 3000, "the structures are not drawn"
    assert _changed(scene, _scene_pixels(no_tool, panel_px)) > 200, "the tool is not drawn"
    assert values["sigma"] == expected_sigma  # the panel's sigma is the recording's at that tick
    assert values["t [s]"] == f"{tl.t[i]:.3f}"
    assert values["regime"] == tl.regime[i] and values["operating structure"] == (tl.operating[i] or "none")
    assert values["|F_T| [N]"] == f"{tl.force_norm[i]:.3f}"

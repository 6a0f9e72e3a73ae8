"""A real browser opens the viewers the service runs beside it, from the addresses the cockpit gets in
`/api/state`: Rerun's web viewer (a WebGL canvas, on chromium's software rasterizer) connected to the live
stream, and the viser scene (its page connects to the scene's server), in the cockpit's 3D tab wide enough for
viser's desktop layout."""

from __future__ import annotations

import time

import pytest

from server.api.config import ServiceConfig
from server.api.main import create_app
from tests.conftest import app_in_uvicorn

pytestmark = [pytest.mark.browser, pytest.mark.slow]
DRAWN = "[...document.querySelectorAll('canvas')].some(c => c.width > 300)"  # a sized WebGL canvas


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """The bench app with `--rerun serve` and the viser scene in uvicorn, a hand-driven run going."""
    folder = tmp_path_factory.mktemp("viewers-browser")
    app = create_app(ServiceConfig(data_dir=folder, rerun="serve", viser=True))
    with app_in_uvicorn(app) as url:
        app.state.session.call("start", {"mode": "realtime"})
        yield url, app


def viewer_urls(page, base: str) -> dict:
    """What the cockpit page reads: /api/state's viewers, fetched from the page itself."""
    page.goto(base + "/")
    return page.evaluate("fetch('/api/state').then(r => r.json()).then(s => s.viewers)")


def test_the_rerun_web_viewer_loads_from_the_cockpits_address(service, page):
    base, _ = service
    page.set_viewport_size({"width": 1200, "height": 800})
    urls = viewer_urls(page, base)
    assert urls["rerun"].startswith("http://127.0.0.1:") and "url=rerun%2Bhttp" in urls["rerun"]
    errors = []
    page.on("pageerror", errors.append)
    page.goto(urls["rerun"])
    page.wait_for_function(DRAWN, timeout=60_000)
    assert "Rerun" in page.title()
    assert not errors, errors


def test_the_viser_scene_loads_and_connects(service, page):
    base, app = service
    urls = viewer_urls(page, base)
    scene = app.state.viewers.scene
    before = len(scene.server.get_clients())
    page.goto(urls["viser"])
    deadline = time.monotonic() + 60
    while len(scene.server.get_clients()) <= before:
        assert time.monotonic() < deadline, "the viser page did not connect to the scene's server"
        time.sleep(0.1)
    page.wait_for_function(DRAWN, timeout=60_000)


def test_the_cockpits_3d_tab_gives_viser_its_desktop_layout_within_the_panel(service, page):
    base, _ = service
    page.set_viewport_size({"width": 1280, "height": 800})
    page.goto(base + "/")
    page.wait_for_selector("#link-status[data-state=open]", timeout=15000)
    page.click("#tabbutton-scene")
    page.wait_for_selector("#scene-frame:not([hidden])", timeout=15000)
    scene = None
    deadline = time.monotonic() + 30
    while scene is None:
        assert time.monotonic() < deadline, "the 3D tab's frame did not load"
        scene = next((f for f in page.frames if f != page.main_frame and f.url.startswith("http")), None)
        time.sleep(0.1)
    scene.wait_for_load_state()
    assert scene.evaluate("innerWidth") >= 576  # below: viser's phone layout, its sheet over the scene
    frame, box = page.locator("#scene-frame").bounding_box(), page.locator("#scene-box").bounding_box()
    assert box["width"] < 576  # the tab's panel is narrower than viser's desktop layout: the frame is scaled
    assert frame["width"] <= box["width"] + 1 and frame["height"] <= box["height"] + 1

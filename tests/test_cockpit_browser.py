"""A real browser opens the cockpit page and sees the service status it fetched from the API."""

import pytest

pytestmark = pytest.mark.browser


def test_cockpit_shows_service_status(live_server, page):
    page.goto(live_server + "/")
    status = page.locator("#status")
    status.wait_for()
    page.wait_for_function("document.getElementById('status').textContent.startsWith('ok')", timeout=10000)
    assert status.text_content().startswith("ok (version ")

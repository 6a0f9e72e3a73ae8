"""The service answers /api/health and serves the cockpit page from any working directory."""

from fastapi.testclient import TestClient

from server.api.main import create_app


def test_health_reports_ok_and_version():
    with TestClient(create_app()) as client:
        response = client.get("/api/health")
    assert response.status_code == 200
    body = response.json()
    assert body["status"] == "ok"
    assert body["version"]


def test_cockpit_page_is_served(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with TestClient(create_app()) as client:
        response = client.get("/")
    assert response.status_code == 200
    assert "hilbench" in response.text

"""The service answers /api/health and serves the cockpit page from any working directory."""

from fastapi.testclient import TestClient

from server.api.main import create_app


def test_health_reports_ok_and_version():
    with TestClient(create_app(), base_url="http://127.0.0.1:8000") as client:
        response = client.get("/api/health")
    assert response.status_code == 200
    body = response.json()
    assert body["status"] == "ok"
    assert body["version"]


def test_cockpit_page_is_served(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with TestClient(create_app(), base_url="http://127.0.0.1:8000") as client:
        response = client.get("/")
    assert response.status_code == 200
    assert "hilbench" in response.text


def test_api_docs_load_everything_from_the_bench_itself():
    """/docs is Swagger UI vendored from its npm package: no script or style from another host."""
    import re

    with TestClient(create_app(), base_url="http://127.0.0.1:8000") as client:
        page = client.get("/docs").text
        sources = re.findall(r'(?:src|href)="([^"]+)"', page) + re.findall(r"url: '([^']+)'", page)
        assert sources and all(s.startswith("/") for s in sources), sources
        for source in sources:
            assert client.get(source).status_code == 200, source

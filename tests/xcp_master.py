"""pyxcp (a real XCP master) connected to a service's XCP slave, for the XCP tests."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

from pyxcp import Master
from pyxcp.config import create_application_from_config, set_application


def xcp_application(port: int, protocol: str = "TCP"):
    """pyxcp's configuration for 127.0.0.1:`port` over TCP or UDP, made its current one (a DAQ policy reads
    it when it is made)."""
    app = create_application_from_config(
        {"Transport": {"Eth": {"host": "127.0.0.1", "port": port, "protocol": protocol}}},
        log_level=logging.ERROR)
    set_application(app)
    return app


@contextmanager
def xcp_master(port: int, protocol: str = "TCP", policy=None) -> Iterator[Master]:
    """A connected pyxcp master on 127.0.0.1:`port` over TCP or UDP (disconnected at the end)."""
    app = xcp_application(port, protocol)
    with Master("eth", config=app, policy=policy) as master:
        master.connect()
        try:
            yield master
        finally:
            master.disconnect()


@contextmanager
def xcp_service(folder, port: int) -> Iterator:
    """A FastAPI TestClient of the service with its XCP slave on `port`, once its kernels are loaded."""
    from fastapi.testclient import TestClient

    from server.api.config import ServiceConfig
    from server.api.main import create_app
    from server.service.session import Session
    from tests.conftest import issued, ready

    session = Session(folder)
    with TestClient(create_app(ServiceConfig(data_dir=folder, xcp_port=port), session=session),
                    base_url="http://127.0.0.1:8000") as client:
        ready(session)
        client.headers.update(issued(client, "rest"))
        yield client

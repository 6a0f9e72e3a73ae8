"""The FastAPI service: REST, WebSocket and the static cockpit."""

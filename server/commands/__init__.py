"""One module per CLI verb; each exposes `register(subparsers)` and is listed in `server.cli`."""

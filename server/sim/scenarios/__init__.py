"""Scenarios and their records: driver profiles (closed loop and open loop) read from YAML and run,
their expectations, and recordings (CSV with a units sidecar, or MDF4). May import `loop` and every layer
below it; nothing of `reference`."""

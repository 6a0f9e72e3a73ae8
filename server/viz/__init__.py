"""Read-only sinks of published frames: Rerun traces and the viser 3D scene."""

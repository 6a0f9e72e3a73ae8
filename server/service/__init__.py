"""The live session: the thread that owns the closed loop, its pacing, commands, control lease, frames,
recordings, snapshots, the run registry and replay. Knows nothing of HTTP (server.api is thin over it)."""

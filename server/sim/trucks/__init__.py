"""What a truck is: the parameter types (engine, curves, gears, masses, axles, limits), the built-in
preset, and the VECTO job import with its file formats. A bottom layer: imports nothing else of
server.sim; `params` reads no file, the presets and the VECTO import build on it."""

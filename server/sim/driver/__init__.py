"""The driver (seeds/001, 3.5 "driver simulation"): the controls a driver operates (`controls`), the
driver model that follows a speed cycle (`model`) and its compiled task (`kernels`), and speed cycles
(`cycles`). May import `plant`, `ecu`, `events`, `trucks`."""

"""The first source's event blocks (seeds/000, "Key Concept"): comparator, latch, reset integrator and
logic gates with events located inside the step and compensated, and the conventional fixed-step
integrators they are measured against. The bottom layer: imports nothing else of server.sim."""

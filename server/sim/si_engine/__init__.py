"""The first source's own system: a V-6 spark-ignition engine in closed loop (issue 26).

Crossley and Cook's (1991) mean-value engine with each cylinder's stroke mode from the crank angle
crossing 0, pi, 2 pi and 3 pi through the bench's compensated comparator (server.sim.events), its ECU,
sensors and actuators, a variable-step reference and the source's Table 1 on it. It imports only
server.sim.events below it, never the truck's plant or ECU.
"""

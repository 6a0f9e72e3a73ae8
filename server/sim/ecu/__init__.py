"""The engine control unit and its wiring (seeds/001, 3.5): the vehicle unit FMR and the injection
unit PLD, their map look-ups, frames and compiled task, the CAN bus with its DBC, the crank and cam
sensors, analog sensors and injection valves, fault relays and diagnosis. May import `events`, `trucks`;
nothing of the plant, the driver or the loop (the loop wires the ECU to the plant)."""

"""The closed loop (seeds/001, Fig. 6): plant, sensors, fault relays, ECU over CAN, injection valves,
turbocharger and driver in one `ClosedLoop`, and the compiled periods (`periods`) that run it. May import
every layer below: `driver`, `identify`, `plant`, `ecu`, `events`, `trucks`."""

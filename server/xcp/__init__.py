"""The bench's ECU as an XCP-on-Ethernet slave (ASAM MCD-1 XCP 1.x) with its generated A2L (ASAP2)."""

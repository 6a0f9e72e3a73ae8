"""Everything that computes; imports nothing from server.api or server.viz."""

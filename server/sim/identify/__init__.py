"""System identification (seeds/001, 3.3): LOLIMOT, the identification of the turbocharger's
charge-air pressure model from recorded or simulated data (`turbo`), and the identified model as the
closed loop's sampled-data turbocharger (`surrogate`). May import `plant`, `events`, `trucks`."""

"""hilbench: a software hardware-in-the-loop test bench for diesel truck engine control."""

__version__ = "0.1.0"

"""rtctl: a hardware-in-the-loop style real-time control runtime (see README.md)."""

__version__ = "0.1.0"

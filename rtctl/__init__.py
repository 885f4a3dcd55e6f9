"""rtctl: a hardware-in-the-loop style real-time control runtime (see README.md)."""

from rtctl import _moved

__version__ = "0.2.0"

_moved.install()  # old import paths of the 0.2 layout change, for one release

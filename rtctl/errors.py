"""Error hierarchy: one root, typed by phase (style of python-can's exceptions).

Bad arguments to numerical functions raise ``ValueError`` (or a subclass of it), so that
callers from a notebook get the built-in type they expect.
"""


class RtctlError(Exception):
    """Root of every error rtctl raises on purpose."""


class ConfigError(RtctlError, ValueError):
    """A scenario or spec file is wrong. ``where`` names the file and key."""

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.file = file
        self.key = key
        self.message = message
        where = ", ".join(p for p in (f"file {file}" if file else "", f"key '{key}'" if key else "") if p)
        super().__init__(f"{where}: {message}" if where else message)


class ModelError(RtctlError, ValueError):
    """A model or controller parameter is invalid (names the parameter)."""


class SolverError(RtctlError):
    """A numerical solver failed at run time (infeasible, max iterations, NaN)."""


class RuntimeFault(RtctlError):
    """A fault detected in the running loop (stale/NaN sensor, overrun, leaving the certified set)."""

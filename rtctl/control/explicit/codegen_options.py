"""Choices of the table code generators (kept apart so the CLI can list them without
importing numpy/scipy-heavy modules: ``rtctl --help`` and every ECU/node start load the CLI)."""

LANGUAGES = ("python", "c")  # generated-code targets
C_REALS = ("double", "float")  # scalar type of the C export
DEFAULT_BUDGET_KB = 512  # size budget of the generated code [kB]
LOCATIONS = ("auto", "sequential", "tree")  # point location in the generated code

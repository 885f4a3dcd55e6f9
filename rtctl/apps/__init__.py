"""The applications: each one a subpackage with a ``registry.py`` that names its task types,
metric kinds, reproduction cases, benchmarks, CLI commands and run reviews (:mod:`rtctl.registry`
lists this directory to find them). Nothing generic imports an application's code."""

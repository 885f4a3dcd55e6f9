"""Viewing runs: the data-driven view layout, the rerun live view / replay and its blueprint."""

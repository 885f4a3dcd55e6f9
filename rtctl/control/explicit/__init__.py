"""Explicit MPC: the mp-QP solver, the table file format and its evaluation (no mp-QP import: the 1 ms task loads only this), the table builder, code generation (Python, C)."""

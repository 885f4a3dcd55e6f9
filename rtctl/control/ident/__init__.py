"""Identification: ARX/OE least squares (sysid) and polynomial NARX models."""

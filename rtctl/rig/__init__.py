"""Run assembly: scenario files, building a run, the CAN rig (bus, ECU and node processes), the bus CLI and the CAN report."""

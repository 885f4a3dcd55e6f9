"""The wet clutch (thesis 5.6-5.8): the controller side of the two-level learning NMPC.

Where its parts are:
- plant: ``plants/clutch.py`` (model ``wet_clutch``), ECU frames ``drivers/dbc/clutch_ecu.dbc``;
- specs: ``specs/clutch_fill*.toml`` (fill model and certified table), ``specs/clutch_slip_model.json``
  (identified slip NARX); tables: ``tables/clutch_fill_runtime.npz`` and its generated Python;
- scenarios: ``rtctl/scenarios/clutch_2l.toml`` (in-process) and ``rig.toml`` (over CAN);
  campaign ``rtctl/campaigns/clutch_robustness.toml``;
- here: reference (5.21), engagement metrics, learning laws (5.23)/(5.24), the sequencer, fill,
  slip and supervisor tasks, identification (``rtctl identify``), reproductions, the benchmark;
  ``registry.py`` names what it adds to rtctl.
"""

"""The hydrostatic drivetrain (thesis ch. 6): the controller side of the distributed NMPC.

Where its parts are:
- plant: ``plants/hydrostat.py`` (model ``hydrostat``), ECU frames ``drivers/dbc/hydrostat_ecu.dbc``,
  agent messages ``drivers/dbc/dnmpc_agents.dbc``;
- scenarios: ``rtctl/scenarios/hydrostat_dnmpc.toml`` and the hydrostat half of ``rig.toml``;
  campaign ``rtctl/campaigns/hydrostat_robustness.toml``;
- here: the DNMPC agent / CNMPC / PID tasks, the sum-ratio PID (6.28-6.31), reproductions
  (open loop, DNMPC), scaling and plots, the benchmark; ``registry.py`` names what it adds.
The generic algorithms it runs live in ``rtctl/control/distributed``.
"""

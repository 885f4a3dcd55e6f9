"""Campaigns: many simulated-clock runs of one scenario with varied parameters, run by Dask.

A campaign file (``rtctl.campaign.spec``) names a base scenario, the parameters to vary
(paths into the scenario, ``rtctl.campaign.paths``; lists, grids, seeded draws,
``rtctl.campaign.sampling``), the metrics to read from each run directory
(``rtctl.campaign.metrics``) and a stop rule. ``rtctl campaign FILE`` (``rtctl.campaign.cli``)
runs every case on a Dask ``LocalCluster`` or an existing Dask scheduler
(``rtctl.campaign.executor``), stores each case and one results table
(``rtctl.campaign.store``) and writes the summary with plots (``rtctl.campaign.summary``).
"""

"""The scaling study's figures (rtctl.apps.hydrostat.scaling): what is counted and timed."""

from __future__ import annotations

import numpy as np
import pytest

from plants.hydrostat_chain import ChainParams, chain_model
from rtctl.control.distributed.dnmpc import DNMPCConfig, SequentialDNMPC
from rtctl.apps.hydrostat.scaling import CAN_HOP_MS, SimulationCounter, measure


def test_simulation_counter_counts_trajectory_samples_times_states_and_passes_results_through():
    m = chain_model(ChainParams(3))
    ref = chain_model(ChainParams(3))
    cnt = SimulationCounter(m)
    U = np.full((4, 5, 3), 40.0)
    assert np.array_equal(m.simulate(m.x0, U), ref.simulate(ref.x0, U))
    m.advance(m.x0, np.full(3, 40.0))
    assert cnt.take() == (4 * 5 * 6 + 6, 2)
    assert cnt.take() == (0, 0)


def test_one_sweep_simulates_what_algorithm_9_needs_per_agent():
    """Per agent and sample: its copy advanced one sample, one batch of base + its own G
    column (2 trajectories × N2), one candidate (1 × N2) — unless the step is zero."""
    M = 4
    model = chain_model(ChainParams(M))
    cnt = SimulationCounter(model)
    dn = SequentialDNMPC(model, DNMPCConfig(), u_min=12.0, u_max=100.0, u0=40.0)
    y0 = model.output(model.x0)
    dn.step(0, y0, y0 + 5.0, model.d0)
    dn.step(1, y0, y0 + 5.0, model.d0)
    n_x = 2 * M
    per_agent = n_x * (1 + 2 * 5 + 5)
    assert cnt.take()[0] == 2 * M * per_agent - M * n_x  # no advance at the first sample


def test_scaling_row_separates_total_work_slowest_agent_and_sequential_latency():
    row = measure(3, samples=4, hop_ms=0.5)
    assert row["dnmpc_work_ms"] >= row["dnmpc_slowest_agent_ms"] > 0
    assert row["dnmpc_slowest_agent_ms"] >= row["dnmpc_work_ms"] / 3 - 1e-12  # max ≥ mean of the agents
    assert row["dnmpc_latency_ms"] == pytest.approx(row["dnmpc_work_ms"] + 2 * 0.5)
    assert row["dnmpc_latency_can_ms"] == pytest.approx(row["dnmpc_work_ms"] + 2 * CAN_HOP_MS)
    assert row["dnmpc_traj_states"] > 0 and row["cnmpc_traj_states"] > 0
    assert "dnmpc_agent_ms" not in row


def test_drivetrain_repeats_are_identical_runs_and_the_minimum_is_below_each():
    from rtctl.apps.hydrostat.scaling import measure_drivetrain

    r = measure_drivetrain(30, repeats=2)
    mo = r["min_over_repeats"]
    assert mo["repeats"] == 2
    # a per-sample minimum over runs is at most the first run's figure, sample by sample
    assert mo["dnmpc_work_mean_ms"] <= r["dnmpc_work"]["mean_ms"] + 1e-12
    assert mo["cnmpc_max_ms"] <= r["cnmpc"]["max_ms"] + 1e-12
    assert r["dnmpc_traj_states_max"] == 2 * 3 * (1 + 2 * 5 + 5)
    assert r["cnmpc_bases_reused"] > 0 and r["cnmpc_traj_states_if_base_resimulated"] > r["cnmpc_traj_states"]
    assert "min_over_repeats" not in measure_drivetrain(5)


def test_drivetrain_thesis_cnmpc_is_a_third_controller_that_leaves_the_two_unchanged():
    from rtctl.apps.hydrostat.scaling import measure_drivetrain

    with_t = measure_drivetrain(25)
    without = measure_drivetrain(25, with_thesis=False)
    assert "thesis_cnmpc" not in without
    for k in ("dnmpc_traj_states", "cnmpc_traj_states", "cnmpc_traj_states_max", "cnmpc_bases_reused", "cnmpc_iterations"):
        assert with_t[k] == without[k], k
    t = with_t["thesis_cnmpc"]
    it = t["iterations"]
    assert t["cap_hits"] == 0 and it["max"] < t["config"]["safety_cap_iterations"]
    assert it["mean"] > with_t["cnmpc_iterations"]["mean"]  # iterated to tol_u, past the LM cap of 10
    # per sample: advance (3) + first base (15) + per iteration 2 G columns (30) + 0..1+lam_retries candidates (15 each)
    assert 18 + 30 * it["mean"] <= t["traj_states"] <= 18 + (30 + 5 * 15) * it["mean"]
    assert t["over_dnmpc_mean"] == pytest.approx(t["cpu"]["mean_ms"] / with_t["dnmpc_work"]["mean_ms"])
    assert t["over_dnmpc_traj_states"] == pytest.approx(t["traj_states"] / with_t["dnmpc_traj_states"])

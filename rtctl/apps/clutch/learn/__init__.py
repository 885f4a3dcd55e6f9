"""Appendix-B learning baselines on the wet clutch (2L-ILC, iterative optimisation, GA, PGPE)
and their comparison with the 2L-NMPC. One module per job:

* :mod:`.current_profile` — the five-parameter current signal of fig. B.4 (GA, PGPE);
* :mod:`.bench` — one engagement of the simulated clutch under a given current signal, on the
  simulated 1 ms clock, scored (jerk, engagement time, (5.34)/(5.36), divergence);
* :mod:`.reward` — the reward/fitness (B.5);
* :mod:`.ga`, :mod:`.pgpe` — the model-free searches (B.3.1, B.3.2);
* :mod:`.ilc` — first-order ILC (B.1)-(B.3); :mod:`.ilc_clutch` — the 2L-ILC on the clutch;
* :mod:`.io_ocp` — the two-phase optimal control problem (B.4); :mod:`.io_clutch` — IO on the clutch;
* :mod:`.compare` — the comparison (``rtctl reproduce clutch-learning``).
"""

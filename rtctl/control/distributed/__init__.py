"""Distributed control (ch. 6): plant-wide models, the cooperative DNMPC of algorithm 9, its centralised baseline, distributed RLS (6.2.2)."""

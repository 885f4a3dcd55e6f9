"""The linear EPSAC family (ch. 2): EPSAC, its step maps and reference filter, the state-space MPC, the Diophantine closed form, PAMPC (ch. 4), frequency margins, PID."""

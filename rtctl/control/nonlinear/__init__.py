"""NEPSAC (ch. 5): nonlinear EPSAC with Levenberg-Marquardt damped iterations."""

"""Process models: polynomials, input-output models (2.1), their state-space realisations (2.25-2.31), nonlinear and MIMO models, ZOH sampling."""

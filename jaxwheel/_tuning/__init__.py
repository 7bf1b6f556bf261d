"""Damper tuning: the objectives (critical speed, Hopf speed, cycle amplitude, RMS
response), the forward-mode response, parameter sensitivities, and the
bound-constrained quasi-Newton optimiser behind `tune`."""

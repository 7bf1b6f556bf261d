"""The event-driven integrator of the Filippov system and what runs on it: the system
(its modes and switching rules), the integration loop, `simulate`, the Poincare map,
the result types and parameter sweeps."""

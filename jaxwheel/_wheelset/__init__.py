"""The physical model: the parameters, the creep forces of the contact, the damper's
friction law, the coefficients derived from the parameters once, and the side and
sliding vector fields of the Filippov system (`MODEL.md`)."""

"""Periodic orbits: the multiple-shooting solver on the Poincare section, the orbit
and its branch of cycles with their bifurcations, the symmetric hunting cycle, and
the critical speed (the fold of the cycle branch)."""

"""Stationary states: the boundary equilibria and the stuck set, their branches, the
Hopf bifurcations of the boundary equilibria and their first Lyapunov coefficient."""

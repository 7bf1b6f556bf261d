"""What the long runs show: the bifurcation diagram of Poincare points over a speed
grid, the Lyapunov spectrum, and the classification of an attractor (stationary,
periodic and its period, quasi-periodic or chaotic; its symmetry)."""

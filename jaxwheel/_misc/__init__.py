"""Building blocks used everywhere: jaxtyping aliases, forward-mode helpers, the
value-printing `__repr__`, the user warning, the compilation cache and the
vectorisable elementary functions. Imports nothing else of jaxwheel."""

"""Pseudo-arclength continuation of solution branches, and the lenses that name the
parameter (or parameters) a branch, a sweep or a tuning runs in."""

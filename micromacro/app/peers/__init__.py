"""Runners for independent codes (LAMMPS), used by the peer comparisons in tests and benchmarks."""

"""piezolab: domain library (pure numpy/scipy, no I/O)."""

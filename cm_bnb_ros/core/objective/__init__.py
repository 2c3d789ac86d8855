"""The smooth objective: the C1 cut-Gaussian contrast, its derivatives and its Newton ascent (private numba kernels behind validated functions)."""

"""The smooth objective: the C1 cut-Gaussian contrast, its derivatives and its Newton ascent.

Private numba kernels behind validated functions.
"""

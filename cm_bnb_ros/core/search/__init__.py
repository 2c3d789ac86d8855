"""The global search: branch-and-bound (Algorithm 1 of the paper) and its primal heuristics."""

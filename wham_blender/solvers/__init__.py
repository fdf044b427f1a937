"""Stage 3, solvers: the per-frame baseline, the open WHAM network and its solver, and the official WHAM
network with its solver."""

"""Optimizers over fiber designs: the paper's GA, CMA-ES, AFPO, RL (later issues). Not built yet."""

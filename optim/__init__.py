"""Optimizers over fiber designs on the batched simulator: the paper's GA (``ga``), CMA-ES (``cmaes``),
age-fitness Pareto optimization (``afpo``), RL through stable-baselines3 (``rl``), one run loop with run
folders and checkpoints (``run``), the paper's tables (``report``) and equal-budget comparisons (``compare``).
"""

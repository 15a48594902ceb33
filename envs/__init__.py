"""FiberSheet-v0, the Gymnasium environment (issue: the env). Not built yet."""

"""Measuring one solve: the timing protocol, isolation, peak memory, the residuals (metrics)."""

"""Tick-level closed-loop measurement: latency tails, deadline misses, fixed-budget accuracy
(the `dualnet-bench realtime` and `recommend` commands)."""

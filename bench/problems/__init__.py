"""Problem sets: rollout along a task, the speed budget, the verified cache, export."""

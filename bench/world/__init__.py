"""The world the QPs come from: robots (Pinocchio, example-robot-data, URDF), trajectories,
poses, joint limits."""

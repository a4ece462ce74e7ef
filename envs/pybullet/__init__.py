"""pybullet environments."""

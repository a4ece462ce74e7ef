"""maniskill environments."""

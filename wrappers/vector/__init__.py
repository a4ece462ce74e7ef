"""Vector-env twins of the wrappers."""

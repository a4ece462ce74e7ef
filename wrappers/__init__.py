"""Gymnasium wrappers, installed as ``dt_gym.wrappers``."""

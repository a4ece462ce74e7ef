"""Datasets: the episode structure, HDF5 recording and reading, sliding windows for training."""

from dt_gym.data.episode import DataFormatError, Episode

__all__ = ["Episode", "DataFormatError"]

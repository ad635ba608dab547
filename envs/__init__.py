"""Environments: anatomy, tasks, observation, reward, metrics and the TorchRL/Gymnasium wrappers."""

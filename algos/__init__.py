"""Agents, losses, planners, replay and training loops. Sees environments only through TorchRL."""

"""Soft actor-critic with an LSTM observation embedder (stEVE's SAC, Karstensen et al. 2024)."""

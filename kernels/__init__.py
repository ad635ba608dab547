"""Warp kernels: the numerical core (rods, contact, signed distances). Imports no torch/torchrl/hydra."""

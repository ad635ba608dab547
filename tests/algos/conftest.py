"""Shared fixtures of the agent tests."""

import pytest
import torch


@pytest.fixture
def one_torch_thread():
    """Small tensors run fastest on one thread (two threads spin against other jobs on the 2 CI cores)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)

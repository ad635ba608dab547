"""Algorithm registry (`algos/registry.py`)."""

import pytest

from algos.agent import Agent
from algos.registry import available_algorithms, make_agent


def test_sac_is_registered_and_unknown_names_are_refused():
    assert "sac" in available_algorithms(), available_algorithms()
    agent = make_agent("sac", {"lstm_hidden_size": 8, "head_hidden_sizes": [8]}, obs_dim=30, action_dim=4, num_tasks=5)
    assert isinstance(agent, Agent) and agent.sequence_length == 30, agent.sequence_length
    with pytest.raises(ValueError, match="unknown algorithm 'ppo'; valid algorithms are .*sac"):
        make_agent("ppo", {}, obs_dim=30, action_dim=4, num_tasks=5)

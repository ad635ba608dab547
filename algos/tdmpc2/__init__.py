"""TD-MPC2 (Hansen et al., ICLR 2024) with multi-task + termination, an LSTM embedder and batched MPPI."""

from algos.tdmpc2.agent import TdMpc2Agent, TdMpc2Policy, build_tdmpc2_agent
from algos.tdmpc2.config import MODEL_SIZES, TdMpc2Config

__all__ = ["MODEL_SIZES", "TdMpc2Agent", "TdMpc2Config", "TdMpc2Policy", "build_tdmpc2_agent"]

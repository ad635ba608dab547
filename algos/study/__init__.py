"""The paper's study (Robertshaw et al. 2025): evaluation of agents on fixed episodes, statistics,
tables and figures (`scripts/evaluate.py`), and the whole train-collect-train-compare protocol as
one cached, resumable command (`scripts/pipeline.py`)."""

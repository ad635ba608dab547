"""Episode outcome classes (`envs/outcomes.py`): the route test, the order of the classes, and the
environment's records agreeing with its own tip positions."""

from types import SimpleNamespace

import numpy as np
import torch

from envs.config import EnvConfig
from envs.outcomes import (
    FAULT,
    FOLDED,
    OUT_OF_TIME,
    OUTCOMES,
    RECENT_STEPS,
    STALLED,
    SUCCESS,
    WRONG_BRANCH,
    OutcomeTracker,
    route_matrix,
)
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv


def tree():
    """Two patients: 0 -> 1 -> {2, 3} and, offset by 4, 4 -> {5, 6}."""
    return SimpleNamespace(vessel_parent=np.array([-1, 0, 1, 1, -1, 4, 4]), patient_vessel_offset=np.array([0, 4, 7]))


def test_route_matrix_holds_each_target_and_its_ancestors_only():
    on = route_matrix(tree())
    assert on[2].tolist() == [True, True, True, False, False, False, False]
    assert on[3].tolist() == [True, True, False, True, False, False, False]
    assert on[6].tolist() == [False] * 4 + [True, False, True]
    assert on.sum() == 1 + 2 + 3 + 3 + 1 + 2 + 2


def test_classes_follow_their_order_fault_success_wrong_branch_folded_time_stall():
    tracker = OutcomeTracker(tree(), 6, torch.device("cpu"))
    ids = torch.arange(6)
    path = torch.full((6,), 100.0, dtype=torch.float64)
    tracker.reset(ids, path, torch.zeros(6, dtype=torch.float64), torch.full((6,), 1))
    # env 0: gains late; 1: gained early then nothing; 2: in the sibling branch; 3: folded; 4, 5: reached / fault
    step = torch.full((6,), 5, dtype=torch.int64)
    gain = torch.tensor([90.0, 80.0, 100.0, 100.0, 100.0, 100.0], dtype=torch.float64)
    tracker.update(step, gain, gain + 10.0, torch.zeros(6, dtype=torch.float64), torch.tensor([1, 1, 3, 1, 1, 1]))
    later = torch.full((6,), 5 + RECENT_STEPS, dtype=torch.int64)
    path = torch.tensor([85.0, 80.0, 100.0, 100.0, 100.0, 100.0], dtype=torch.float64)
    proximal = path + 10.0
    proximal[3] = path[3] - 2 * 3.0  # the tip farther from the target than the wire behind it
    tracker.update(later, path, proximal, torch.full((6,), 30.0, dtype=torch.float64), torch.tensor([1, 1, 3, 1, 1, 1]))
    reached = torch.tensor([False, False, False, False, True, True])
    fault = torch.tensor([False, False, False, False, False, True])
    code, vessel = tracker.classify(later, torch.full((6,), 2), reached, fault)
    assert code.tolist() == [OUT_OF_TIME, STALLED, WRONG_BRANCH, FOLDED, SUCCESS, FAULT], [OUTCOMES[c] for c in code]
    assert vessel.tolist() == [1, 1, 3, 1, 1, 1]
    # the wire fed in (30 mm) beyond the tip's progress (0 to 20 mm): buckling shows as slack
    assert tracker.slack_mm.tolist() == [15.0, 10.0, 30.0, 30.0, 30.0, 30.0]


def test_episode_records_name_the_vessel_the_tip_ended_in_and_whether_it_is_on_the_route():
    env = ThromboNavEnv(batch_size=[6], config=EnvConfig(patients=("P01",), tasks=("A3L", "A3R"), max_steps=25), seed=3)
    td = env.reset()
    generator = torch.Generator().manual_seed(0)
    finder = env.sim.paths
    seen = 0
    for _ in range(25):
        action = torch.rand(6, ACTION_DIM, generator=generator) * 2 - 1
        action[:, 2] = action[:, 2].abs()  # mostly forward, so the tip reaches the bifurcations
        scales = env.sim.scale.clone()  # the episodes' scales and targets, before a reset redraws them
        targets = env.sim.target_vessel_index.clone()
        stepped, after = env.step_and_maybe_reset(td.set("action", action))
        td = stepped["next"]
        done = td["done"].reshape(-1)
        if not done.any():
            td = after
            continue
        tips = td["tip_position_mm"][done].double().numpy()
        scale = scales[done].double().numpy()  # each episode's own augmentation
        vessel, _ = finder.project(tips, np.zeros(len(tips), dtype=np.int64), scale)
        names = env.patients[0].vessel_names
        for k, env_id in enumerate(torch.nonzero(done).flatten().tolist()):
            recorded = int(td["episode_end_vessel"][env_id])
            assert names[recorded] == names[int(vessel[k])], (names[recorded], names[int(vessel[k])])
            target = names[int(targets[env_id])]
            on_route = names[recorded] in env.patients[0].ancestry(target)
            outcome = OUTCOMES[int(td["episode_outcome"][env_id])]
            success = bool(td["episode_success"][env_id])
            assert (outcome == "success") == success, (outcome, success)
            if not success:
                assert (outcome == "wrong_branch") == (not on_route), (outcome, names[recorded], target)
            seen += 1
        td = after
    assert seen >= 6, f"{seen} episodes ended; expected at least all 6 at the 25-step limit"

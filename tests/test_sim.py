"""The simulator (advguide.sim, advguide.expert, advguide.rollout): env determinism, the expert on both tasks, sub-task
bookkeeping, rollouts with and without the operator, LeRobot datasets read back by load_chunks, trials accepted by
load_trials, and input errors."""
import os
os.environ.setdefault("MUJOCO_GL", "egl")
import subprocess
import sys
import numpy as np
import pandas as pd
import pytest

pytest.importorskip("gym_aloha")
from advguide.sim import ACTION_DIM, FPS, MAX_STEPS, check_action, completed_subtasks, make_env
from advguide.expert import Expert, Operator
from advguide.rollout import HoldPolicy, collect, load_sim, rollout, run_trials, write_dataset
from advguide.trials import load_trials


def test_reset_is_deterministic_per_seed():
    env = make_env("insertion", seed=0)
    a, _ = env.reset(seed=7)
    b, _ = env.reset(seed=7)
    c, _ = env.reset(seed=8)
    np.testing.assert_array_equal(a["objects"], b["objects"])
    np.testing.assert_array_equal(a["qpos"], b["qpos"])
    assert not np.allclose(a["objects"], c["objects"])
    hold = np.r_[a["mocap"][:7], 1, a["mocap"][7:], 1]
    env.reset(seed=7)
    x = [env.step(hold)[0]["qpos"] for _ in range(5)]
    env.reset(seed=7)
    y = [env.step(hold)[0]["qpos"] for _ in range(5)]
    np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("task,seed", [("transfer", 0), ("transfer", 3), ("insertion", 0), ("insertion", 3)])
def test_expert_succeeds_with_monotone_stages_matching_reward(task, seed):
    ep = rollout(make_env(task), Expert(task), seed=seed)
    assert ep["success"] and ep["termination"] == "success" and ep["failure"] == ""
    assert ep["n_frames"] <= MAX_STEPS[task]
    assert np.all(np.diff(ep["completed"]) >= 0) and ep["completed"][0] == 0
    done, bad = completed_subtasks(ep["reward"])
    assert bad == -1 and done[-1] == 4
    np.testing.assert_array_equal(ep["completed"][1:], done[:-1])        # frame labels = bookkeeping of the rewards
    np.testing.assert_array_equal(ep["stage"][1:], ep["reward"][:-1])
    assert ep["intervention"].sum() == 0 and ep["source"] == "rollout"


def test_bookkeeping_rules():
    done, bad = completed_subtasks([0, 1, 0, 2, 0, 4])
    assert done.tolist() == [0, 1, 1, 2, 2, 4] and bad == -1
    assert completed_subtasks([0, 1, 3])[1] == 2                       # second phase before the first is done


def test_do_nothing_times_out_with_no_progress():
    ep = rollout(make_env("transfer"), HoldPolicy(horizon=25), seed=2, max_steps=150)
    assert ep["termination"] == "timeout" and not ep["success"] and ep["completed_final"] == 0
    assert ep["n_frames"] == 150 and ep["action"].shape == (150, ACTION_DIM) and not ep["intervention"].any()


def test_operator_takes_over_and_hands_back():
    ep = rollout(make_env("transfer"), HoldPolicy(), seed=0, operator=Operator("transfer", patience=1.0), max_steps=300)
    iv = ep["intervention"]
    first = int(np.flatnonzero(iv)[0])
    assert first == FPS                                               # after 1 s without progress
    back = first + int(np.flatnonzero(~iv[first:])[0])                 # handed back ...
    assert ep["completed"][back] > ep["completed"][first]              # ... once the sub-task completed
    assert ep["takeovers"] >= 2 and ep["source"] == "takeover"


def test_dataset_round_trip(tmp_path):
    eps = (collect("transfer", [1], "demo", image_size=(16, 16), image_every=10)
           + collect("transfer", [2], "takeover", policy=HoldPolicy(), operator=Operator("transfer", patience=1.0),
                     image_size=(16, 16), image_every=10, max_steps=160))
    ct = load_sim(write_dataset(tmp_path / "ds", eps))
    assert ct.groupby("episode").size().tolist() == [-(-e["n_frames"] // FPS) for e in eps]
    assert ct.groupby("episode").source.first().astype(str).tolist() == ["demo", "takeover"]
    assert ct.groupby("episode").success.first().tolist() == [True, False]
    assert ct[ct.source == "demo"].human.all()
    tk = ct[ct.source == "takeover"]
    iv = eps[1]["intervention"]
    np.testing.assert_allclose(tk.human_frac.to_numpy(), [iv[i:i + FPS].mean() for i in range(0, len(iv), FPS)])
    assert not tk.human.iloc[0] and tk.human.iloc[1]                   # policy first, operator from 1 s on
    assert (ct.subtask >= 0).all() and (ct.subtask <= 3).all()
    from advguide.data import read_frames
    from advguide.embed import chunk_frames
    fr = read_frames(tmp_path / "ds", ["episode_index", "index", "rendered"])
    shown = fr["index"][(fr["episode_index"] == 0) & fr["rendered"].astype(bool)]
    ims = chunk_frames(tmp_path / "ds", shown, "observation.images.top").astype(int)
    assert len(ims) > 5 and np.abs(ims[-1] - ims[0]).mean() > 1                    # the stored frames show the motion


def test_run_trials_passes_load_trials():
    tr = run_trials(HoldPolicy(), "insertion", schedule=[0, 5], condition="SFT Init", max_steps=40)
    again = load_trials(tr)
    assert again.termination.tolist() == ["timeout", "timeout"] and again.progress.tolist() == [0.0, 0.0]
    assert tr.init_id.tolist() == [0, 5] and (tr.n_subtasks == 4).all()
    pd.testing.assert_frame_equal(again, tr)                            # already the records load_trials makes


def test_run_trials_records_any_condition_for_the_caller_to_check():
    sched = pd.DataFrame({"init_id": [3], "day": [2], "block": [1]})
    tr = run_trials(Expert("insertion"), "insertion", schedule=sched, condition="expert")
    assert tr.condition.tolist() == ["expert"] and tr.success.tolist() == [True] and tr.progress.tolist() == [1.0]
    assert list(tr.columns[:11]) == ["task", "condition", "trial", "day", "block", "init_id", "completed", "n_subtasks",
                                     "progress", "success", "termination"]
    pd.testing.assert_frame_equal(load_trials(tr, conditions=("expert",)), tr)
    with pytest.raises(ValueError, match="unknown value 'expert'"): load_trials(tr)   # the caller's check


def test_simulator_imports_no_analysis():
    code = "import sys, advguide.rollout; print(' '.join(m for m in sys.modules if m.startswith('advguide.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert {"advguide.sim", "advguide.expert", "advguide.rollout"} <= set(out)
    assert not {"advguide.trials", "advguide.figures", "advguide.study"} & set(out), out


def test_bad_inputs_name_the_problem():
    with pytest.raises(ValueError, match="unknown task 'stack'"): make_env("stack")
    env = make_env("transfer")
    with pytest.raises(ValueError, match=r"expected shape \(16,\)"): env.step(np.zeros(14))
    a = np.r_[env.observe()["mocap"][:7], 1, env.observe()["mocap"][7:], 1]
    a[2] = np.nan
    with pytest.raises(ValueError, match="non-finite value at index 2"): check_action(a)
    with pytest.raises(ValueError, match=r"shape \(H, 16\)"): rollout(env, lambda obs: np.zeros(16), max_steps=5)
    with pytest.raises(ValueError, match="unknown task"): run_trials(HoldPolicy(), "push", 1)
    with pytest.raises(ValueError, match="no initial conditions"): run_trials(HoldPolicy(), "transfer", 0)
    with pytest.raises(ValueError, match="privileged"): Expert("transfer").act({"qpos": np.zeros(14), "ee": np.zeros(14)})

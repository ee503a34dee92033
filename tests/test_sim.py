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
from advguide.sim import ACTION_DIM, FPS, MAX_STEPS, PHASE_SPLIT, check_action, completed_subtasks, make_env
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
    done, bad = completed_subtasks(ep["reward"], PHASE_SPLIT[task])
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


# --- the batched trial runner (rollout_batch / run_trials(batch=)) ---

def _tiny_actor_policy(task, seed=0):
    "An untrained small ActorPolicy whose chunks hover around the start pose (normalisers from a hold chunk)."
    torch = pytest.importorskip("torch")
    from advguide.actor import Actor, ActorConfig, ActorData, ActorPolicy
    from advguide.embed import BlobEncoder
    enc, env = BlobEncoder(8), make_env(task)
    hold = HoldPolicy(50)(env.observe())
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(64, enc.dim + 28))
    act = hold[None] + rng.normal(0, 0.03, (64, 50, ACTION_DIM))
    torch.manual_seed(seed)
    return ActorPolicy(Actor(ActorConfig(hidden=32, n_layers=1, seed=seed), ActorData(obs, act)), enc)


class _Spy:
    "Wraps a policy and logs the state of every observation it is queried on (shared by its shallow copies)."
    camera = "top"
    def __init__(self, policy, log): self.policy, self.log = policy, log
    def reset(self, seed): self.policy.reset(seed)
    def __call__(self, obs):
        self.log.append(obs["qpos"].copy())
        return self.policy(obs)
    def act_batch(self, obs, copies):
        self.log.extend(o["qpos"].copy() for o in obs)
        return self.policy.act_batch(obs, [self.policy] * len(obs))


@pytest.mark.parametrize("task", ["transfer", "insertion"])
def test_batched_runner_at_batch_1_gives_the_per_trial_records(task):
    pol, kw = _tiny_actor_policy(task), dict(image_every=5, execute=10, max_steps=120)   # renders it can skip
    a_log, b_log = [], []
    a = run_trials(_Spy(pol, a_log), task, [100, 101], **kw)
    b = run_trials(_Spy(pol, b_log), task, [100, 101], batch=1, **kw)
    pd.testing.assert_frame_equal(a, b)                                  # bit-identical columns
    assert len(a_log) == len(b_log) == 2 * 12
    np.testing.assert_array_equal(np.array(a_log), np.array(b_log))     # the same states at every query
    assert np.abs(np.diff(np.array(a_log)[:12], axis=0)).max() > 1e-3   # ... of arms that moved


def test_batched_runner_matches_the_loop_with_an_operator_and_at_full_batch():
    op, seeds = Operator("transfer", patience=1.0), [3, 4, 5]
    loop = run_trials(HoldPolicy(), "transfer", seeds, operator=op, max_steps=300)
    assert loop.progress.mean() > 0.2 and (loop.intervention_frac > 0).all()   # non-trivial: the operator works
    for batch in (2, 64):    # no batched forward: identical at any batch, slots refilled as episodes end
        pd.testing.assert_frame_equal(run_trials(HoldPolicy(), "transfer", seeds, operator=op, max_steps=300,
                                                 batch=batch), loop)


def test_batched_actor_outcome_rates_agree_with_the_loop():
    pol, op, seeds = _tiny_actor_policy("insertion"), Operator("insertion", patience=1.0), range(200, 206)
    kw = dict(operator=op, image_every=10, execute=10, max_steps=250)
    loop = run_trials(pol, "insertion", seeds, **kw)
    full = run_trials(pol, "insertion", seeds, batch=64, **kw)
    assert loop.completed.sum() > 0                                      # the operator makes progress
    for col in ("progress", "success"):
        d = full[col].astype(float) - loop[col].astype(float)           # paired by seed
        half = 1.96 * max(d.std(ddof=1), 1e-12) / np.sqrt(len(d))
        assert abs(d.mean()) <= half or d.abs().max() == 0, (col, d.tolist())


def test_subtasks_are_passed_by_every_success_and_hold_real_shares():
    """Issue 18: gym-aloha's staged reward left transfer's chunks by sub-task at 486 / 15 / 439 / 0 (its stage 3 never
    occurs: a left gripper touching a cube in the air is already stage 4). The sub-task stages from contact and pose
    events give every sub-task frames in each expert success, and at least three sub-tasks >= 10 % of the chunks."""
    for task, seeds in (("transfer", range(6)), ("insertion", range(6))):
        env, starts, gym_stages, every = make_env(task), [], set(), set(range(4))
        for s in seeds:
            ep = rollout(env, Expert(task), seed=s)
            assert ep["success"], (task, s)
            every &= {k for k in range(4) if int(ep["entered"].sum()) >> k & 1}
            starts += ep["subtask"][::FPS].tolist()
        share = np.bincount(starts, minlength=4) / len(starts)
        assert sum(share[k] >= 0.1 for k in every) >= 3, (task, every, share)
        if task == "transfer": assert every == {0, 1, 2, 3}
    env, ex = make_env("transfer", seed=1), Expert("transfer", seed=1)
    for _ in range(MAX_STEPS["transfer"]):
        stage = env.step_quiet(ex.act(env.observe()))
        gym_stages.add(env._env.task.gym_reward(env.physics))
        if stage == 4: break
    assert 3 not in gym_stages and 4 in gym_stages          # gym-aloha's reward skips the hand-over the stages now keep


def test_a_cube_dropped_on_the_open_left_gripper_is_not_a_transfer():
    """gym-aloha scores any left-finger contact with the cube off the table as transferred; the stage needs the left
    gripper closing on it (`GRIPPING`) with the right one clear."""
    from advguide.sim import _Transfer
    c = {"left": True, "right": False, "table": False}
    cube = np.r_[0.0, 0.5, 0.2, 1, 0, 0, 0]
    assert _Transfer.gym_staged(c) == 4
    assert _Transfer.staged(c, cube, np.r_[0.2, 0.5, 0.2], left_grip=1.0) == 0      # lying on the open gripper
    assert _Transfer.staged(c, cube, np.r_[0.2, 0.5, 0.2], left_grip=0.3) == 4      # gripped, right gripper 20 cm away
    assert _Transfer.staged(c, cube, np.r_[0.0, 0.5, 0.22], left_grip=0.3) == 3     # right gripper still at the cube

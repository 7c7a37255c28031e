import os
import warnings

import gymnasium as gym
import numpy as np
import torch
import pytest

from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.env.env_state import get_env_state, set_env_state
from gops_dsacd.trainer.buffer.replay_buffer import ReplayBuffer
from gops_dsacd.trainer.sampler.off_sampler import OffSampler


def _batch(start, n, obs_dim=3):
    i = np.arange(start, start + n, dtype=np.float32)
    return {"obs": np.repeat(i[:, None], obs_dim, 1), "act": i[:, None], "rew": i, "obs2": np.repeat(i[:, None], obs_dim, 1) + 1,
            "done": (i % 2 == 0).astype(np.float32), "trunc": (i % 3 == 0).astype(np.float32)}


def test_buffer_wraps_around_and_keeps_newest():
    buf = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=10)
    buf.add_batch(_batch(0, 7))
    buf.add_batch(_batch(7, 6))  # 13 written into 10 slots
    assert len(buf) == 10 and buf.ptr == 3
    assert sorted(buf.data["rew"].tolist()) == list(range(3, 13))
    sample = buf.sample_batch(500)
    assert set(sample["rew"].numpy().astype(int).tolist()) <= set(range(3, 13))
    assert np.allclose(sample["obs2"][:, 0].numpy(), sample["rew"].numpy() + 1)  # rows stay aligned
    buf.add_batch(_batch(100, 25))  # larger than the buffer: newest 10 kept
    assert sorted(buf.data["rew"].tolist()) == list(range(115, 125))


def test_mirror_augmentation_flips_about_half_the_rows_and_leaves_the_stored_data_alone():
    buf = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=100, seed=1,
                       buffer_mirror_obs_signs=[1, -1, 1], buffer_mirror_act_signs=[-1])
    buf.add_batch(_batch(1, 50))
    s = buf.sample_batch(4000)
    obs, act, obs2, rew = (s[k].numpy() for k in ("obs", "act", "obs2", "rew"))
    flipped = obs[:, 1] < 0
    assert 0.46 < flipped.mean() < 0.54  # a fair coin per row: 4000 draws, ~5 standard deviations of margin
    assert np.array_equal(obs[:, 0], rew) and np.array_equal(obs[:, 2], rew)  # kept entries untouched
    assert np.array_equal(np.abs(obs[:, 1]), rew) and np.array_equal(act[:, 0] < 0, flipped)
    assert np.array_equal(obs2[:, 1] < 0, flipped) and np.array_equal(obs2[:, 0], rew + 1)  # same flip per row
    assert np.all(buf.data["obs"][:50] > 0) and np.all(buf.data["act"][:50] > 0)  # the buffer itself is unchanged


@pytest.mark.parametrize("obs_signs, act_signs, match", [
    ([1, -1], [-1], "buffer_mirror_obs_signs=.*3 entries"),
    ([1, -1, 2], [-1], "buffer_mirror_obs_signs=.*each 1 or -1"),
    ([1, -1, 1], [1, 1], "buffer_mirror_act_signs=.*1 entries"),
    ([1, -1, 1], None, "go together"),
])
def test_mirror_signs_are_checked_before_anything_is_stored(obs_signs, act_signs, match):
    with pytest.raises(ValueError, match=match):
        ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=10, buffer_mirror_obs_signs=obs_signs,
                     buffer_mirror_act_signs=act_signs)


def test_mirror_sign_keys_are_validated_in_the_config():
    from gops_dsacd.utils.config import ConfigError, validate_config
    with pytest.raises(ConfigError, match="buffer_mirror_act_signs.*1 and -1"):
        validate_config({"buffer_mirror_act_signs": [0, 1]})
    assert validate_config({"buffer_mirror_obs_signs": None})["buffer_mirror_obs_signs"] is None


def test_buffer_state_roundtrip():
    a = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=8, seed=1)
    a.add_batch(_batch(0, 11))
    b = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=8, seed=2)
    b.load_state_dict(a.state_dict())
    assert np.array_equal(a.sample_batch(16)["rew"].numpy(), b.sample_batch(16)["rew"].numpy())


def test_buffer_state_shares_the_rows_and_survives_torch_save(tmp_path):
    """The checkpoint's rows are tensors over the buffer's own memory (numpy copies, pickled, cost about 7 times the
    buffer per checkpoint); torch.save / torch.load round-trips them, and numpy rows of older checkpoints load."""
    a = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=8, seed=1)
    a.add_batch(_batch(0, 5))
    state = a.state_dict()
    assert state["data"]["obs"].data_ptr() == a.data["obs"].ctypes.data
    torch.save(state, tmp_path / "buf.pt")
    for loaded in (torch.load(tmp_path / "buf.pt", weights_only=False),
                   {**state, "data": {k: v.numpy().copy() for k, v in state["data"].items()}}):
        b = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=8, seed=2)
        b.load_state_dict(loaded)
        assert all(np.array_equal(a.data[k][:5], b.data[k][:5]) for k in a.data)


def test_buffer_warns_when_too_large(monkeypatch):
    import gops_dsacd.trainer.buffer.replay_buffer as rb

    monkeypatch.setattr(rb, "available_memory_bytes", lambda: 1024)
    with pytest.warns(ResourceWarning, match="buffer_max_size"):
        rb.ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=1000)


def test_add_batch_refuses_fields_of_the_wrong_shape():
    buf = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=10)
    good = {"obs": np.zeros((4, 3)), "act": np.zeros((4, 1)), "rew": np.zeros(4), "obs2": np.zeros((4, 3)),
            "done": np.zeros(4), "trunc": np.zeros(4)}
    buf.add_batch(good)
    for key, bad in (("obs", np.zeros((4, 1))), ("done", np.zeros(1)), ("rew", np.zeros((4, 1)))):
        with pytest.raises(ValueError, match=rf"field '{key}' has shape .*allowed: \({4}"):
            buf.add_batch({**good, key: bad})  # [4, 1] obs and length-1 done were broadcast silently
    with pytest.raises(KeyError, match="no 'trunc'"):
        buf.add_batch({k: v for k, v in good.items() if k != "trunc"})
    assert len(buf) == 4


def test_a_checkpointed_buffer_of_other_field_shapes_or_missing_fields_is_refused_before_loading():
    """numpy broadcast 1-wide rows into every column of a wider buffer; a missing field was a bare KeyError."""
    small = ReplayBuffer(obsv_dim=1, action_dim=1, buffer_max_size=8)
    small.add_batch({"obs": np.full((3, 1), 7.0), "act": np.zeros((3, 1)), "rew": np.zeros(3),
                     "obs2": np.zeros((3, 1)), "done": np.zeros(3), "trunc": np.zeros(3)})
    wide = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=8)
    with pytest.raises(ValueError, match=r"field 'obs' has shape \(3, 1\), this buffer takes \(3, 3\)"):
        wide.load_state_dict(small.state_dict())
    state = small.state_dict()
    del state["data"]["trunc"]
    with pytest.raises(ValueError, match=r"lacks the fields \['trunc'\]"):
        ReplayBuffer(obsv_dim=1, action_dim=1, buffer_max_size=8).load_state_dict(state)
    assert len(wide) == 0


def test_the_memory_check_counts_reclaimable_cache_as_available(monkeypatch):
    """SC_AVPHYS_PAGES is MemFree: with a warm page cache a buffer that fits was warned about."""
    import io

    import gops_dsacd.trainer.buffer.replay_buffer as rb

    meminfo = "MemTotal:       24000000 kB\nMemFree:          100000 kB\nMemAvailable:   20000000 kB\n"
    monkeypatch.setattr(rb, "open", lambda *a, **k: io.StringIO(meminfo), raising=False)
    assert rb.available_memory_bytes() == 20_000_000 * 1024


def test_humanoid_million_fits_memory():
    buf = ReplayBuffer(obsv_dim=348, action_dim=17, buffer_max_size=1_000_000)
    assert buf.nbytes < 3.2 * 2**30  # about 2.9 GiB; np.empty commits pages only when written


def test_truncation_is_not_done_and_final_obs_is_stored():
    sampler = OffSampler(env_id="gym_pendulum", sample_batch_size=2, vector_env_num=2, max_episode_steps=5, seed=0)
    batches = [sampler.sample(random_action=True)[0] for _ in range(5)]
    b = {k: np.concatenate([x[k] for x in batches]) for k in batches[0]}
    assert b["trunc"].sum() == 2 and b["done"].sum() == 0  # both envs cut by the time limit at step 5
    cut = np.flatnonzero(b["trunc"])
    # the stored next observation is the last one of the old episode, not the reset one
    nxt_first = sampler.obs
    for i in cut:
        assert not np.allclose(b["obs2"][i], nxt_first[i % 2])
        theta_dot = b["obs2"][i][2]
        assert abs(theta_dot) <= 8.0


class _ZeroPolicy:
    def act(self, obs, deterministic=False):
        import torch
        return torch.zeros(obs.shape[0], 1)


def test_an_episode_begun_under_warm_up_actions_is_not_a_training_return():
    """train_return averages the policy's episodes only: one that began in the warm-up and ended under the policy
    was logged with its random-action rewards in it."""
    sampler = OffSampler(env_id="gym_pendulum", sample_batch_size=1, vector_env_num=1, max_episode_steps=5, seed=0)
    for _ in range(2):
        sampler.sample(random_action=True)
    for _ in range(3):  # the policy ends the episode that began under random actions
        sampler.sample(_ZeroPolicy())
    assert sampler.pop_finished_returns() == []
    for _ in range(2):  # half of the next, policy-only episode, then a resume in another sampler
        sampler.sample(_ZeroPolicy())
    state = sampler.state_dict()
    resumed = OffSampler(env_id="gym_pendulum", sample_batch_size=1, vector_env_num=1, max_episode_steps=5, seed=1)
    resumed.load_state_dict(state)
    for s in (sampler, resumed):
        for _ in range(3):
            s.sample(_ZeroPolicy())
    returns = sampler.pop_finished_returns()
    assert len(returns) == 1 and returns == resumed.pop_finished_returns()


def test_action_scaling_and_bad_actions():
    env = create_env(env_id="gym_pusher")  # action box [-2, 2]
    assert np.allclose(env.action_space.low, -1) and np.allclose(env.action_space.high, 1)
    env.reset(seed=0)
    assert np.allclose(env.env.env.action(np.ones(7)), 2.0)
    assert np.allclose(env.env.env.action(np.full(7, 5.0)), 2.0)  # clipped
    with pytest.raises(ValueError, match="non-finite action"):
        env.step(np.full(7, np.nan))


def test_reward_scale_keeps_raw_reward():
    env = create_env(env_id="gym_pendulum", reward_scale=0.1)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.zeros(1))
    assert np.isclose(r, 0.1 * info["raw_reward"])


@pytest.mark.parametrize("env_id", ["gym_pendulum", "gym_hopper", "gym_ant"])
def test_env_state_restore_is_exact(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = create_env(env_id=env_id)
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        for _ in range(20):
            env.step(rng.uniform(-1, 1, env.action_space.shape))
        state = get_env_state(env)
        acts = rng.uniform(-1, 1, (30,) + env.action_space.shape)
        first = [env.step(a)[:2] for a in acts]
        other = create_env(env_id=env_id)
        other.reset(seed=99)
        data = getattr(other.unwrapped, "data", None)
        set_env_state(other, state)
        # MuJoCo: restored into the env's own MjData, which a renderer's viewers hold (a new one left them drawing
        # the old state)
        assert getattr(other.unwrapped, "data", None) is data
        second = [other.step(a)[:2] for a in acts]
        fresh = create_env(env_id=env_id)  # never reset: gymnasium's checker wanted a reset before the first step
        set_env_state(fresh, state)
        third = [fresh.step(a)[:2] for a in acts]
    for (o1, r1), (o2, r2), (o3, r3) in zip(first, second, third):
        assert np.array_equal(o1, o2) and r1 == r2 and np.array_equal(o1, o3) and r1 == r3


def test_all_paper_tasks_build():
    from gops_dsacd.env.env_gym.gym_mujoco import GYM_TASKS

    dims = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for env_id in GYM_TASKS:
            env = create_env(env_id=env_id)
            dims[env_id] = env.observation_space.shape[0]
            env.close()
    assert dims["gym_humanoid"] == 348 and dims["gym_ant"] == 105 and len(dims) == 10


@pytest.mark.parametrize("env_id,wrong", [("gym_pendulum", np.zeros(2)), ("gym_pendulum", np.zeros(0)),
                                          ("veh_meeting_crossroad", np.zeros(1)), ("toy_bimodal_bandit", np.zeros(2)),
                                          ("toy_mixture_return", np.zeros(()))])
def test_an_action_of_the_wrong_shape_raises_before_numpy_broadcasts_it(env_id, wrong):
    env = create_env(env_id=env_id)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action of shape \(\d?,?\) given to .*; allowed: shape"):
        env.step(wrong)
    env.step(np.zeros(env.action_space.shape))  # the right shape still steps
    env.close()


def test_a_wrapped_buffer_resumed_into_a_larger_one_keeps_its_rows_and_samples_only_written_slots():
    """buffer_max_size may grow on resume: the rows go oldest first and writing goes on after them (the saved ptr
    overwrote kept rows while sampling slots never written, and the critic loss went to inf)."""
    small = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=8)
    small.add_batch(_batch(0, 11))  # rows 3..10 kept, the oldest (3) at slot 3 = ptr
    large = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=16)
    large.load_state_dict(small.state_dict())
    assert large.data["rew"][:8].tolist() == [3, 4, 5, 6, 7, 8, 9, 10] and large.ptr == 8
    large.add_batch(_batch(11, 2))
    assert len(large) == 10 and large.data["rew"][:10].tolist() == list(range(3, 13))
    drawn = large.sample_batch(4000)["rew"].numpy().astype(int)
    assert set(drawn.tolist()) == set(range(3, 13))
    same = ReplayBuffer(obsv_dim=3, action_dim=1, buffer_max_size=8)
    same.load_state_dict(small.state_dict())  # same capacity: the same slots, so a resumed run samples the same
    assert same.ptr == small.ptr and same.data["rew"].tolist() == small.data["rew"].tolist()


def test_a_wrapper_with_state_of_its_own_is_named_when_saving():
    # only the time-limit counter of the wrappers is saved: NormalizeObservation's statistics would be missed
    import gymnasium as gym

    from gops_dsacd.env import env_state

    env = gym.wrappers.NormalizeObservation(gym.make("Pendulum-v1"))
    env.reset(seed=0)
    env_state._WARNED.discard("NormalizeObservation")
    with pytest.warns(UserWarning, match="wrapper NormalizeObservation holds .*obs_rms.*not exact"):
        get_env_state(env)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the package's own envs: nothing to warn about
        for env_id in ("gym_pendulum", "veh_meeting_static_obstacle", "toy_mixture_return"):
            plain = create_env(env_id=env_id)
            plain.reset(seed=0)
            get_env_state(plain)


class _CounterInData(gym.Env):
    """A user env whose step counter lives in `self.data` (skipped as MuJoCo's MjData before) and which holds an
    unpicklable attribute (dropped without a word before)."""

    observation_space = gym.spaces.Box(-1e9, 1e9, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self):
        self.data = 0
        self.callback = lambda: None  # a lambda cannot be pickled

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.data = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.data += 1
        return np.full(1, self.data, np.float32), 0.0, False, False, {}


def test_a_user_env_s_attribute_named_data_is_saved_and_an_unpicklable_one_is_named():
    from gops_dsacd.env import env_state

    env = _CounterInData()
    env.reset(seed=0)
    for _ in range(4):
        env.step(np.zeros(1))
    env_state._WARNED.discard("_CounterInData")
    with pytest.warns(UserWarning, match="_CounterInData holds callback, which cannot be pickled"):
        state = get_env_state(env)
    other = _CounterInData()
    other.reset(seed=0)
    set_env_state(other, state)
    assert other.step(np.zeros(1))[0].tolist() == [5.0]  # was [1.0]: the counter was not saved


def test_env_states_for_another_number_of_envs_are_refused():
    from gops_dsacd.create_pkg.create_env import create_vector_env
    from gops_dsacd.env.env_state import get_vector_env_state, set_vector_env_state

    one = create_vector_env(vector_env_num=1, env_id="gym_pendulum")
    two = create_vector_env(vector_env_num=2, env_id="gym_pendulum")
    one.reset(seed=0)
    two.reset(seed=0)
    with pytest.raises(ValueError, match="1 saved env states for a vector env of 2 envs"):
        set_vector_env_state(two, get_vector_env_state(one))  # zip restored env 0 only
    with pytest.raises(ValueError, match="vector_env_type='asynch'; allowed: 'sync' or 'async'"):
        create_vector_env(vector_env_num=1, vector_env_type="asynch", env_id="gym_pendulum")
    assert isinstance(two, gym.vector.SyncVectorEnv)


def test_a_mujoco_warning_under_w_error_does_not_abort_the_process():
    """MuJoCo's C warning callback raised under -W error, and an exception crossing it aborted the process
    (HalfCheetah-v5 warns at every construction): rc 134, no Python traceback."""
    import subprocess
    import sys

    code = ("from gops_dsacd.create_pkg.create_env import create_env\n"
            "env = create_env(env_id='gym_halfcheetah'); env.reset(seed=0); env.step(env.action_space.sample())\n"
            "print('built')")
    out = subprocess.run([sys.executable, "-W", "error", "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "built" in out.stdout, out.stderr[-2000:]
    assert "MuJoCo warning" in out.stderr and "settotalmass" in out.stderr


@pytest.mark.parametrize("env_id", ["toy_bimodal_bandit", "toy_mixture_return"])
def test_toy_envs_refuse_what_they_cannot_do_before_the_first_step(env_id):
    from gymnasium.error import ResetNeeded

    with pytest.raises(ValueError, match=r"action_dim=0: allowed: an integer >= 1"):
        create_env(env_id=env_id, env_kwargs={"action_dim": 0})
    with pytest.raises(ValueError, match=r"render_mode='rgb_array': allowed: None"):
        create_env(env_id=env_id, render_mode="rgb_array")
    env = create_env(env_id=env_id)
    with pytest.raises(ResetNeeded):  # was a TypeError from the time limit's counter
        env.step(np.zeros(1, dtype=np.float32))
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))


def test_created_envs_pass_gymnasium_s_checker_and_odd_action_spaces_are_refused():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    from gops_dsacd.create_pkg.create_env import create_env, register

    for env_id in ("gym_pendulum", "toy_mixture_return"):  # the wrappers record their arguments, as gymnasium's do
        check_env(create_env(env_id=env_id), skip_render_check=True)

    class OddActions(gym.Env):
        def __init__(self, action_space, max_episode_steps=None, render_mode=None):
            self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,))
            self.action_space = action_space

    for space in (gym.spaces.Box(-1.0, 1.0, (2, 2)), gym.spaces.Discrete(3)):
        register("test_odd_actions", OddActions, overwrite=True, action_space=space)
        with pytest.raises(ValueError, match=r"allowed: a bounded 1-D Box"):
            create_env(env_id="test_odd_actions")

    class OddObservations(gym.Env):  # a Dict space failed with "'Dict' object has no attribute 'low'"
        def __init__(self, max_episode_steps=None, render_mode=None):
            self.observation_space = gym.spaces.Dict({"x": gym.spaces.Box(-1.0, 1.0, (2,))})
            self.action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    register("test_odd_observations", OddObservations, overwrite=True)
    with pytest.raises(ValueError, match=r"OddObservations's observation space is Dict\(.*\); allowed: a Box .*"
                                         r"FlattenObservation"):
        create_env(env_id="test_odd_observations")

    class OffShape(gym.Env):  # an observation of another shape than its space, an old gym 4-tuple step
        def __init__(self, shape=(2,), old_step=False, max_episode_steps=None, render_mode=None):
            self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,))
            self.action_space = gym.spaces.Box(-1.0, 1.0, (1,))
            self.shape, self.old_step = shape, old_step

        def reset(self, seed=None, options=None):
            return np.zeros(self.shape, np.float32), {}

        def step(self, action):
            obs = np.zeros(self.shape, np.float32)
            return (obs, 0.0, False, {}) if self.old_step else (obs, 0.0, False, False, {})

    register("test_off_shape", OffShape, overwrite=True)
    with pytest.raises(ValueError, match=r"OffShape returned an observation of shape \(3,\); its observation_space "
                                         r"has shape \(2,\)"):
        create_env(env_id="test_off_shape", env_kwargs={"shape": (3,)}).reset(seed=0)
    env = create_env(env_id="test_off_shape", env_kwargs={"old_step": True})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"OffShape's step returned 4 values; allowed: the 5 of Gymnasium's API"):
        env.step(np.zeros(1, np.float32))



def test_async_env_workers_outlive_a_job_wide_sigterm_and_a_forced_close_still_ends_them():
    """Slurm or systemd send SIGTERM to every process of the job: the async workers died of it before the trainer
    could finish its iteration and checkpoint (ConnectionResetError, no checkpoint)."""
    import signal
    import time

    from gops_dsacd.create_pkg.create_env import create_vector_env

    venv = create_vector_env(vector_env_num=1, vector_env_type="async", env_id="gym_pendulum")
    try:
        venv.reset(seed=0)
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN  # the dummy env built here left ours alone
        worker = venv.processes[0]
        os.kill(worker.pid, signal.SIGTERM)
        time.sleep(0.5)
        assert worker.is_alive()
        venv.step(np.zeros((1, 1), np.float32))  # the envs still answer
    finally:
        start = time.monotonic()
        venv.close(terminate=True)  # gymnasium's terminate() is a SIGTERM, which the worker now ignores
    assert not worker.is_alive() and time.monotonic() - start < 10


def test_a_state_restores_only_into_an_env_built_the_same_way():
    """A Hopper state restored into a Walker2d failed half way (MuJoCo's buffer sizes) and left the env unable to
    reset; one restored into an env of other kwargs gave no error and silently took on the saved ones."""
    from gops_dsacd.create_pkg.create_env import create_env
    from gops_dsacd.env.env_state import get_env_state, set_env_state

    def stepped(env_id, **kw):
        env = create_env(env_id=env_id, **kw)
        env.reset(seed=0)
        for _ in range(3):
            env.step(np.zeros(env.action_space.shape, np.float32))
        return env

    hopper = stepped("gym_hopper")
    state = get_env_state(hopper)
    walker = stepped("gym_walker2d")
    with pytest.raises(ValueError, match=r"another env than this one: class .*HopperEnv.*Walker2dEnv.*mujoco \[6, 6, 0\] "
                                         r"\(this env: \[9, 9, 0\]\)"):
        set_env_state(walker, state)
    walker.reset(seed=1)  # left as it was
    other = stepped("gym_hopper", env_kwargs={"ctrl_cost_weight": 0.5})
    with pytest.raises(ValueError, match=r"_ctrl_cost_weight=0.001 \(this env: 0.5\)"):
        set_env_state(other, state)
    crossroad = get_env_state(stepped("veh_meeting_crossroad"))
    with pytest.raises(ValueError, match=r"collision_penalty=100.0 \(this env: 999.0\)"):
        set_env_state(stepped("veh_meeting_crossroad", env_kwargs={"collision_penalty": 999.0}), crossroad)
    same = stepped("gym_hopper")
    set_env_state(same, state)  # the same build: restores as before
    assert np.array_equal(same.unwrapped.data.qpos, hopper.unwrapped.data.qpos)


def test_an_observation_beyond_float32_is_refused_not_turned_into_inf():
    from gops_dsacd.env.wrappers import Float32ObservationWrapper

    class Huge(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

        def __init__(self, obs):
            self.obs = np.asarray(obs, dtype=np.float64)

        def reset(self, *, seed=None, options=None):
            return self.obs, {}

        def step(self, action):
            return self.obs, 0.0, False, False, {}

    with pytest.raises(ValueError, match=r"entries \[1\] of magnitude up to 1e\+40.*float32"):
        Float32ObservationWrapper(Huge([0.0, -1e40, 2.0])).reset()
    passed, _ = Float32ObservationWrapper(Huge([np.nan, 1.0, np.inf])).reset()  # the env's own: the NaN guard's
    assert np.isnan(passed[0]) and passed[1] == 1.0 and np.isinf(passed[2]) and passed.dtype == np.float32

import os
import sys

import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
torch.set_num_threads(1)  # 2-core machine: one thread is faster for these small networks and keeps runs repeatable



def pendulum_kwargs(algorithm: str = "SAC", folder: str | None = None, **over) -> dict:
    """A small, fast configuration on Pendulum-v1."""
    value = {"SAC": "ActionValue", "TD3": "ActionValue"}.get(algorithm, "ActionValueDistri")
    policy = {"TD3": "DetermPolicy", "DACER": "DiffusionNet"}.get(algorithm, "StochaPolicy")
    kw = dict(env_id="gym_pendulum", algorithm=algorithm, seed=0, reward_scale=1.0,
              value_func_type="MLP", value_func_name=value, value_hidden_sizes=[32, 32],
              value_hidden_activation="relu", policy_func_type="DIFFUSION" if policy == "DiffusionNet" else "MLP", policy_func_name=policy,
              policy_hidden_sizes=[32, 32], policy_hidden_activation="relu",
              value_learning_rate=1e-3, policy_learning_rate=1e-3, alpha_learning_rate=1e-3,
              max_iteration=40, buffer_warm_size=200, buffer_max_size=10_000, replay_batch_size=32,
              sample_batch_size=2, vector_env_num=2, eval_interval=20, num_eval_episode=1,
              log_save_interval=5, apprfunc_save_interval=20, save_folder=folder, progress_bar=False,
              bias_time_limit="exclude")  # the default "auto" rolls every 200-step evaluation on 459 steps: slow here
    kw.update(over)
    return kw


@pytest.fixture
def small_kwargs(tmp_path):
    def make(algorithm="SAC", **over):
        return pendulum_kwargs(algorithm, str(tmp_path / algorithm), **over)
    return make

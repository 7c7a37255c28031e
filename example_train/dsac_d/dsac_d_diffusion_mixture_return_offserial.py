"""DSAC-D on the toy with a known multimodal return (env_id toy_mixture_return, 2 steps): the return at the start is
gamma * (-1 w.p. 0.7, +2 w.p. 0.3, std 0.1), carried back through one bootstrapped target.

A fast check that the diffusion value network learns a return distribution (about two minutes on a CPU); the
settings are those of tests/test_dsac_d.py. Then compare with the truth:
    python example_run/plot_return_distribution.py <results folder> --iteration last --steps 0,1 --mc 500
DSAC-T trained the same way (tests/test_dsac_d.py trains both) fits one Gaussian across the two modes.
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/dsac_d/dsac_d_diffusion_mixture_return_offserial.py --max_iteration 4000 --seed 1
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "toy_mixture_return",
    "env_kwargs": {"horizon": 2},
    "algorithm": "DSACD",
    "seed": 0,
    "reward_scale": 1.0,
    "vector_env_num": 4,
    "value_func_type": "DIFFUSION",
    "value_func_name": "DiffusionValueNet",
    "value_hidden_sizes": [64, 64, 64],
    "value_hidden_activation": "mish",
    "value_num_steps": 20,
    "value_learning_rate": 3e-3,
    "policy_func_type": "DIFFUSION",
    "policy_func_name": "DiffusionNet",
    "policy_hidden_sizes": [32, 32],
    "policy_hidden_activation": "mish",
    "policy_num_steps": 3,
    "policy_learning_rate": 1e-3,
    "alpha_learning_rate": 1e-3,
    "tau": 0.01,
    "max_iteration": 2000,
    "buffer_warm_size": 256,
    "buffer_max_size": 100_000,
    "replay_batch_size": 128,
    "sample_batch_size": 4,
    "eval_interval": 1000,
    "num_eval_episode": 2,
    "log_save_interval": 500,
    "apprfunc_save_interval": 1000,
    "record_value_bias": False,
    # the algorithm's defaults, written out so that config.json records them
    "gamma": 0.99,
    "delay_update": 2,
    "auto_alpha": True,
    "alpha": 3.0,
    "next_action_policy": "target",
    "explore_noise_scale": 0.1,
    "entropy_num_samples": 200,
    "entropy_num_components": 3,
    "target_entropy_scale": 0.9,
    "delay_alpha_update": 10_000,
}

if __name__ == "__main__":
    main(KWARGS)

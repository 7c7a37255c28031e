"""Soft Actor-Critic with MLP networks on Reacher-v5 (env_id gym_reacher), off-policy serial trainer.

The paper's settings: 1.5 M iterations, each 20 env steps (the paper's "20 parallel environment
interactions"; here 4 envs x 5 steps) and one update of batch 256.
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/sac/sac_mlp_reacher_offserial.py --max_iteration 20000 --seed 1
Results go to results/gym_reacher/SAC_<time>_s<seed>/; continue a run with --resume <that folder>.
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "gym_reacher",
    "algorithm": "SAC",
    "enable_cuda": False,
    "seed": 12345,
    "reward_scale": 0.2,
    "vector_env_num": 4,
    "value_func_type": "MLP",
    "value_func_name": "ActionValue",
    "value_hidden_sizes": [256, 256, 256],
    "value_hidden_activation": "gelu",
    "value_output_activation": "linear",
    "policy_func_type": "MLP",
    "policy_func_name": "StochaPolicy",
    "policy_hidden_sizes": [256, 256, 256],
    "policy_hidden_activation": "gelu",
    "policy_output_activation": "linear",
    "policy_act_distribution": "TanhGaussDistribution",
    "policy_min_log_std": -20.0,
    "policy_max_log_std": 0.5,
    "value_learning_rate": 0.0001,
    "policy_learning_rate": 0.0001,
    "alpha_learning_rate": 0.0003,
    "auto_alpha": True,
    "alpha": 0.2,
    "gamma": 0.99,
    "tau": 0.005,
    "delay_update": 2,  # the spec's MuJoCo table (DSAC-T and DACER code); SAC's own default is 1
    "trainer": "off_serial_trainer",
    "max_iteration": 1_500_000,
    "ini_network_dir": None,
    "buffer_name": "replay_buffer",
    "buffer_warm_size": 10_000,
    "buffer_max_size": 1_000_000,
    "replay_batch_size": 256,
    "sample_interval": 1,
    "sampler_name": "off_sampler",
    "sample_batch_size": 20,
    "evaluator_name": "evaluator",
    "num_eval_episode": 10,
    "eval_interval": 15_000,
    "save_folder": None,
    "apprfunc_save_interval": 50_000,
    "log_save_interval": 1000,
}

if __name__ == "__main__":
    main(KWARGS)

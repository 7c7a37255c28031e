"""DSAC-D (twin diffusion value networks, DiffusionNet policy, entropy regulator) on Humanoid-v5 (env_id gym_humanoid), off-policy serial trainer.

The paper's settings: 1.5 M iterations, each 20 env steps (the paper's "20 parallel environment
interactions"; here 4 envs x 5 steps) and one update of batch 256.
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/dsac_d/dsac_d_diffusion_humanoid_offserial.py --max_iteration 20000 --seed 1
Results go to results/gym_humanoid/DSACD_<time>_s<seed>/; continue a run with --resume <that folder>.
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "gym_humanoid",
    "algorithm": "DSACD",
    "enable_cuda": False,
    "seed": 12345,
    "reward_scale": 0.2,
    "vector_env_num": 4,
    "value_func_type": "DIFFUSION",
    "value_func_name": "DiffusionValueNet",
    "value_hidden_sizes": [512, 512, 512],
    "value_hidden_activation": "mish",
    "value_num_steps": 20,
    "value_schedule": "vp",
    "value_beta_min": 0.1,
    "value_beta_max": 10.0,
    "value_compile_chain": True,
    "value_compile_loss": True,
    "value_norm_mode": "running",
    "value_norm_source": "reward",
    "value_target_statistics": "average",  # target DVNs average the statistics like their parameters
    "value_norm_rate": 0.005,
    "value_mean_estimator": "mean_head",
    "value_mean_head_body": "separate",
    "value_mean_head_target": "mean",
    "value_sample_clip": 5.0,
    "policy_func_type": "DIFFUSION",
    "policy_func_name": "DiffusionNet",
    "policy_hidden_sizes": [512, 512, 512],
    "policy_hidden_activation": "mish",
    "policy_num_steps": 20,
    "policy_schedule": "vp",
    "policy_beta_min": 0.1,
    "policy_beta_max": 10.0,
    "policy_compile_chain": True,  # one torch.compile graph per chain: faster after 1-3 min of compiling, once per machine
    "policy_clip_gradient": "inward",  # a chain stuck at the action bound can come back (docs/results.md, Hopper)
    "value_learning_rate": 0.0001,
    "policy_learning_rate": 0.0001,
    "alpha_learning_rate": 0.03,
    "auto_alpha": True,
    "alpha": 3.0,
    "target_entropy_scale": 0.9,
    "explore_noise_scale": 0.15,
    "delay_alpha_update": 10_000,
    "entropy_num_samples": 200,
    "entropy_num_components": 3,
    "gamma": 0.99,
    "tau": 0.005,
    "delay_update": 2,
    "next_action_policy": "target",
    "target_selection": "lower_mean",
    "bounded_target": False,
    "target_entropy_term": "none",
    "trainer": "off_serial_trainer",
    "max_iteration": 1_500_000,
    "ini_network_dir": None,
    "buffer_name": "replay_buffer",
    "buffer_warm_size": 200_000,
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

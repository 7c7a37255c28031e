"""DACER (DSAC-T critic, diffusion policy, entropy regulator) with a DiffusionNet policy on Pusher-v5 (env_id gym_pusher), off-policy serial trainer.

The paper's settings: 1.5 M iterations, each 20 env steps (the paper's "20 parallel environment
interactions"; here 4 envs x 5 steps) and one update of batch 256.
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/dacer/dacer_diffusion_pusher_offserial.py --max_iteration 20000 --seed 1
Results go to results/gym_pusher/DACER_<time>_s<seed>/; continue a run with --resume <that folder>.
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "gym_pusher",
    "algorithm": "DACER",
    "enable_cuda": False,
    "seed": 12345,
    "reward_scale": 0.2,
    "vector_env_num": 4,
    "value_func_type": "MLP",
    "value_func_name": "ActionValueDistri",
    "value_hidden_sizes": [256, 256, 256],
    "value_hidden_activation": "gelu",
    "value_output_activation": "linear",
    "policy_func_type": "DIFFUSION",
    "policy_func_name": "DiffusionNet",
    "policy_hidden_sizes": [256, 256, 256],
    "policy_hidden_activation": "mish",
    "policy_num_steps": 20,
    "policy_schedule": "vp",
    "policy_beta_min": 0.1,
    "policy_beta_max": 10.0,
    "policy_compile_chain": True,  # one torch.compile graph per chain: faster after 1-3 min of compiling, once per machine
    "policy_clip_gradient": "inward",  # a chain stuck at the action bound can come back (docs/results.md)
    "value_learning_rate": 0.0001,
    "policy_learning_rate": 0.0001,
    "alpha_learning_rate": 0.03,
    "auto_alpha": True,
    "alpha": 3.0,
    "target_entropy_scale": 0.9,
    "explore_noise_scale": 0.1,
    "delay_alpha_update": 10_000,
    "entropy_num_samples": 200,
    "entropy_num_components": 3,
    "gamma": 0.99,
    "tau": 0.005,
    "delay_update": 2,
    "next_action_policy": "online",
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

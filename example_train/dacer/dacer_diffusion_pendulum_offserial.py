"""DACER (DSAC-T critic, diffusion policy, entropy regulator) with a DiffusionNet policy on Pendulum-v1 (env_id gym_pendulum): a fast check that learns in minutes on a CPU.

One env step and one update per iteration; 6 000 iterations reach a return above -300 (random: about -1 200).
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/dacer/dacer_diffusion_pendulum_offserial.py --max_iteration 20000 --seed 1
Results go to results/gym_pendulum/DACER_<time>_s<seed>/; continue a run with --resume <that folder>.
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "gym_pendulum",
    "algorithm": "DACER",
    "enable_cuda": False,
    "seed": 12345,
    "reward_scale": 0.1,
    "vector_env_num": 1,
    "value_func_type": "MLP",
    "value_func_name": "ActionValueDistri",
    "value_hidden_sizes": [64, 64],
    "value_hidden_activation": "gelu",
    "value_output_activation": "linear",
    "policy_func_type": "DIFFUSION",
    "policy_func_name": "DiffusionNet",
    "policy_hidden_sizes": [64, 64],
    "policy_hidden_activation": "mish",
    "policy_num_steps": 20,
    "policy_schedule": "vp",
    "policy_beta_min": 0.1,
    "policy_beta_max": 10.0,
    "value_learning_rate": 0.001,
    "policy_learning_rate": 0.001,
    "alpha_learning_rate": 0.03,
    "auto_alpha": True,
    "alpha": 3.0,
    "target_entropy_scale": 0.9,
    "explore_noise_scale": 0.1,
    "delay_alpha_update": 250,
    "entropy_num_samples": 200,
    "entropy_num_components": 3,
    "gamma": 0.99,
    "tau": 0.005,
    "delay_update": 2,
    "next_action_policy": "online",
    "trainer": "off_serial_trainer",
    "max_iteration": 6000,
    "ini_network_dir": None,
    "buffer_name": "replay_buffer",
    "buffer_warm_size": 1000,
    "buffer_max_size": 100_000,
    "replay_batch_size": 256,
    "sample_interval": 1,
    "sampler_name": "off_sampler",
    "sample_batch_size": 1,
    "evaluator_name": "evaluator",
    "num_eval_episode": 5,
    "eval_interval": 500,
    "save_folder": None,
    "apprfunc_save_interval": 1000,
    "log_save_interval": 250,
}

if __name__ == "__main__":
    main(KWARGS)

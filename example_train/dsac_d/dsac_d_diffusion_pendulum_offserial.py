"""DSAC-D (twin diffusion value networks, DiffusionNet policy, entropy regulator) on Pendulum-v1 (env_id gym_pendulum): a fast check that learns in minutes on a CPU.

One env step and one update of batch 128 per iteration, T = 10 for both chains, 64 x 64 networks: the settings of
tests/test_dsac_d.py::test_dsacd_learns_pendulum. This script as it is (seed 0, 2026-12-23, 5 min on one core beside
other jobs; docs/results.md, "DSAC-D on Pendulum"): evaluations -1 205 at 0, -219 at 5 000, -208 to -204 from 5 500
to 7 000, -101 at 7 500 and 8 000 (the best network is kept as apprfunc_<it>_opt.pkl), with OMP_NUM_THREADS=1.
With torch's 2 threads the same seed gave -107 at 6 500, -827 at 7 500 and -102 at 8 000 (the float sums run in
another order, so the run takes another path). On 2026-12-20, before later changes to the trainer, the same seed
fell from -102 at 6 500 to -662 at 8 000. Random: about -1 200. The earlier settings of this script
(T = 20, batch 256, alpha learning rate 3e-2) stayed at the action bound at -1 438 for 6 000 iterations.
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/dsac_d/dsac_d_diffusion_pendulum_offserial.py --max_iteration 20000 --seed 1
Results go to results/gym_pendulum/DSACD_<time>_s<seed>/; continue a run with --resume <that folder>.
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "gym_pendulum",
    "algorithm": "DSACD",
    "enable_cuda": False,
    "seed": 0,
    "reward_scale": 0.1,
    "vector_env_num": 1,
    "value_func_type": "DIFFUSION",
    "value_func_name": "DiffusionValueNet",
    "value_hidden_sizes": [64, 64],
    "value_hidden_activation": "mish",
    "value_num_steps": 10,
    "value_schedule": "vp",
    "value_beta_min": 0.1,
    "value_beta_max": 10.0,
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
    "policy_hidden_sizes": [64, 64],
    "policy_hidden_activation": "mish",
    "policy_num_steps": 10,
    "policy_schedule": "vp",
    "policy_beta_min": 0.1,
    "policy_beta_max": 10.0,
    "value_learning_rate": 0.001,
    "policy_learning_rate": 0.001,
    "alpha_learning_rate": 0.001,
    "auto_alpha": True,
    "alpha": 3.0,
    "target_entropy_scale": 0.9,
    "explore_noise_scale": 0.1,
    "delay_alpha_update": 500,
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
    "max_iteration": 8000,
    "ini_network_dir": None,
    "buffer_name": "replay_buffer",
    "buffer_warm_size": 500,
    "buffer_max_size": 10_000,
    "replay_batch_size": 128,
    "sample_interval": 1,
    "sampler_name": "off_sampler",
    "sample_batch_size": 1,
    "evaluator_name": "evaluator",
    "num_eval_episode": 5,
    "eval_interval": 500,
    "save_folder": None,
    "apprfunc_save_interval": 4000,
    "log_save_interval": 500,
}

if __name__ == "__main__":
    main(KWARGS)

"""DACER (DSAC-T critic, diffusion policy, entropy regulator) with a DiffusionNet policy on the static-obstacle
scenario (env_id veh_meeting_static_obstacle): pass an obstacle on the reference line on the left or the right.

A short CPU budget: one env step and one update per iteration, 100-step episodes, 2 x 128 networks, T = 10 denoising
steps, alpha every 250 updates; the learning rates are those that kept DSAC-T stable here. Measured
(docs/results.md, "four seeds of the DSAC-D script"): at 20 000 iterations seed 0 never passed the obstacle; at
40 000 (about 20 minutes beside another run) seeds 0 and 1 had no collision in 100 fresh episodes (returns -32.5 and
-25.3), seed 0 from its last network only. Run with OMP_NUM_THREADS=1 on a small CPU. Then
    python example_run/analyze_static_obstacle.py results/veh_meeting_static_obstacle/DACER_<time>_s<seed>
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/dacer/dacer_diffusion_veh_meeting_static_obstacle_offserial.py --max_iteration 60000 --seed 1
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "veh_meeting_static_obstacle",
    "algorithm": "DACER",
    "enable_cuda": False,
    "seed": 0,
    "reward_scale": 1.0,
    "vector_env_num": 1,
    "value_func_type": "MLP",
    "value_func_name": "ActionValueDistri",
    "value_hidden_sizes": [128, 128],
    "value_hidden_activation": "gelu",
    "value_output_activation": "linear",
    "policy_func_type": "DIFFUSION",
    "policy_func_name": "DiffusionNet",
    "policy_hidden_sizes": [128, 128],
    "policy_hidden_activation": "mish",
    "policy_num_steps": 10,
    "policy_schedule": "vp",
    "policy_beta_min": 0.1,
    "policy_beta_max": 10.0,
    "value_learning_rate": 3e-4,
    "policy_learning_rate": 3e-4,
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
    "max_iteration": 40000,
    "ini_network_dir": None,
    "buffer_name": "replay_buffer",
    "buffer_warm_size": 2000,
    "buffer_max_size": 100_000,
    "replay_batch_size": 256,
    "sample_interval": 1,
    "sampler_name": "off_sampler",
    "sample_batch_size": 1,
    "evaluator_name": "evaluator",
    "num_eval_episode": 20,
    # an evaluation episode fails where it collides, leaves the road or stalls (stops in the road: below 1 m/s for
    # 0.5 s; counted in evaluation.csv); the best networks (apprfunc_<it>_opt.pkl) are those of the fewest
    # failures, then the highest return: by return alone DSAC-D's crossroads runs kept networks that collided in
    # fresh episodes over collision-free ones, and a DSAC-T network stopped in the road in 63 of 90 (docs/results.md)
    "eval_failure_keys": ["collision", "off_road", "stalled"],
    "best_network_criterion": "fewest_failures",
    "eval_interval": 2000,
    "save_folder": None,
    "apprfunc_save_interval": 2000,
    "log_save_interval": 500,
}

if __name__ == "__main__":
    main(KWARGS)

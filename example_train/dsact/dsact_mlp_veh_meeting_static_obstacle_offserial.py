"""DSAC-T with MLP networks on the static-obstacle scenario (env_id veh_meeting_static_obstacle): pass an obstacle
standing on the reference line, on the left or on the right (both equally good), and come back to the line.

A short CPU budget: one env step and one update per iteration, 100-step episodes, 2 x 128 networks. Measured
(docs/results.md): in the seed-0 run of 2026-12-12 the policy was collision-free in every evaluation from iteration
8 000 on, and returned about -33 (a scripted swerve: -31) from 26 000 (10 minutes on a shared 2-core CPU with
OMP_NUM_THREADS=1; learning rates of 1e-3 were faster to a first collision-free policy and then unstable). Over
seeds 0 to 5 (section "four seeds of the DSAC-D script") four of six best networks were collision-free in 100 fresh
episodes (seed 4: -17.4); seed 2 never passed the obstacle. Small networks on a small CPU: run with
OMP_NUM_THREADS=1 (two threads competing with other jobs were many times slower here). Then
    python example_run/analyze_static_obstacle.py results/veh_meeting_static_obstacle/DSACT_<time>_s<seed> --runs 50
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/dsact/dsact_mlp_veh_meeting_static_obstacle_offserial.py --max_iteration 40000 --seed 1
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "veh_meeting_static_obstacle",
    "algorithm": "DSACT",
    "enable_cuda": False,
    "seed": 0,
    "reward_scale": 1.0,
    "vector_env_num": 1,
    "value_func_type": "MLP",
    "value_func_name": "ActionValueDistri",
    "value_hidden_sizes": [128, 128],
    "value_hidden_activation": "gelu",
    "value_output_activation": "linear",
    "policy_func_type": "MLP",
    "policy_func_name": "StochaPolicy",
    "policy_hidden_sizes": [128, 128],
    "policy_hidden_activation": "gelu",
    "policy_output_activation": "linear",
    "policy_act_distribution": "TanhGaussDistribution",
    "policy_min_log_std": -20.0,
    "policy_max_log_std": 0.5,
    "value_learning_rate": 3e-4,
    "policy_learning_rate": 3e-4,
    "alpha_learning_rate": 3e-4,
    "auto_alpha": True,
    "alpha": 0.2,
    "gamma": 0.99,
    "tau": 0.005,
    "delay_update": 2,
    "next_action_policy": "target",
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
    "apprfunc_save_interval": 4000,
    "log_save_interval": 500,
}

if __name__ == "__main__":
    main(KWARGS)

"""DSAC-T with MLP networks on the crossroads scenario (env_id veh_meeting_crossroad): drive straight through an
intersection while a surrounding vehicle of a hidden style (aggressive, normal, conservative) crosses.

A short CPU budget: one env step and one update per iteration, 100-step episodes, 2 x 128 networks. Measured
(docs/results.md): with the env's default reward the policy was collision-free in every evaluation from iteration
10 000 on and over 90 fresh episodes at 18 000 (about 10 minutes on a shared 2-core CPU with OMP_NUM_THREADS=1;
learning rates of 1e-3 learned faster but unstably); with this script's larger lateral weight, 30 000 iterations (5
minutes alone) gave no collision in 90 fresh episodes in two seeds and 8 to 23 cm of steady-state lateral error
(20 and 22 cm on 2026-12-25). With --env_kwargs '{reward_weights: {lateral: 5.0}, collision_penalty: 500.0}'
seed 0 keeps 6.4 cm with no collision, but seed 1's networks stop in the road (stall) in 63 of 90 fresh episodes;
adding error_clips: {speed: 8.0} (a standing ego pays the whole speed error) all but removes the stalls (the
clean best networks stall in none of 90), at 8 and 21 cm
(docs/results.md, "stopping in the road"). The same override with --max_iteration 150000 (about 35 minutes),
seeds 0 to 3: every network from 50 000 on clean in 90 fresh episodes; the kept networks hold 4.4 to 5.1 cm, and
seed 1's of 90 000 3.7 / 1.8 / 4.7 cm per style, the paper's < 5 cm; at 200 000 3.7 to 7.4 cm (docs/results.md,
"DSAC-T to 200 000").
Small networks on a small CPU: run with OMP_NUM_THREADS=1 (two threads competing with other jobs were many times
slower here). Then
    python example_run/analyze_crossroad.py results/veh_meeting_crossroad/DSACT_<time>_s<seed> --runs 20
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/dsact/dsact_mlp_veh_meeting_crossroad_offserial.py --max_iteration 40000 --seed 1
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "veh_meeting_crossroad",
    # The lateral tracking weight 10 times the env's default (0.1 per m^2): with 0.1 a 30 cm offset costs 0.009 a
    # step and the policies kept 23 to 130 cm off the lane centre; with 1.0 DSAC-T, DACER and DSAC-D kept 4 to
    # 33 cm at 30 000 iterations (docs/results.md, "Crossroads: a larger lateral weight")
    "env_kwargs": {"reward_weights": {"lateral": 1.0}},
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
    "max_iteration": 30000,
    "ini_network_dir": None,
    "buffer_name": "replay_buffer",
    "buffer_warm_size": 2000,
    "buffer_max_size": 100_000,
    "replay_batch_size": 256,
    "sample_interval": 1,
    "sampler_name": "off_sampler",
    "sample_batch_size": 1,
    "evaluator_name": "evaluator",
    # 90 evaluation episodes (DSAC-D: 20.4 against 17.6 min per 30 000 iterations with 20). A policy that
    # collides in 2 % of episodes shows a collision in 20 only one time in three: with 20, the DSAC-D script's
    # seed 1 kept a network that collides twice in 90 fresh episodes (docs/results.md, "The best networks by
    # fewest failures"). The evaluation draws no training randomness: the networks are the same either way
    "num_eval_episode": 90,
    # an evaluation episode fails where it collides, leaves the road or stalls (stops in the road: below 1 m/s for
    # 0.5 s; counted in evaluation.csv); the best networks (apprfunc_<it>_opt.pkl) are those of the fewest
    # failures, then the highest return: by return alone DSAC-D's crossroads runs kept networks that collided in
    # fresh episodes over collision-free ones, and a DSAC-T network stopped in the road in 63 of 90 (docs/results.md)
    "eval_failure_keys": ["collision", "off_road", "stalled"],
    "best_network_criterion": "fewest_failures",
    "eval_interval": 5000,
    "save_folder": None,
    "apprfunc_save_interval": 5000,
    "log_save_interval": 500,
}

if __name__ == "__main__":
    main(KWARGS)

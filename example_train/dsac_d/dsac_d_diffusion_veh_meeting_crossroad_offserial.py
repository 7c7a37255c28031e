"""DSAC-D (twin diffusion value networks, DiffusionNet policy, entropy regulator) on the crossroads scenario
(env_id veh_meeting_crossroad): drive through an intersection while a vehicle of a hidden style crosses.

A short CPU budget: one env step and one update per iteration, 100-step episodes, 2 x 128 networks, T = 10 denoising
steps, alpha every 250 updates; the learning rates are those that kept DSAC-T stable here; results of this script:
docs/results.md. At 30 000 iterations, seeds 0 and 1, about 21 minutes each beside another run (2026-12-25):
the best networks (of the fewest failed evaluation episodes, then the highest return, over 90 episodes) have no
collision in 90 fresh episodes, 33.6 and 17.6 cm of steady-state lateral error, returns -26.1 and -15.9.
Ranked by the return of 20 episodes, as before 2026-12-25, the same runs kept networks with 9 collisions and 10
off-road exits (seed 0) and 2 collisions (seed 1) in 90 ("The best networks by fewest failures"). To put every
saved network through the same fresh episodes, use
    python example_run/evaluate_vehicle_episodes.py <folder> --iteration all --episodes 90
For closer tracking, pass --env_kwargs '{reward_weights: {lateral: 5.0}, collision_penalty: 500.0}' together with
--value_norm_shift -260 --value_norm_scale 50, the normalisation matched to those returns. Every network from
10 000 iterations on was then collision-free in two seeds, at 11 to 28 cm ("Crossroads: every saved network").
Run with OMP_NUM_THREADS=1 on a small CPU. Then
    python example_run/analyze_crossroad.py results/veh_meeting_crossroad/DSACD_<time>_s<seed>
Copy this file and edit KWARGS, or override any key on the command line, e.g.
    python example_train/dsac_d/dsac_d_diffusion_veh_meeting_crossroad_offserial.py --max_iteration 40000 --seed 1
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "veh_meeting_crossroad",
    # The lateral tracking weight 10 times the env's default (0.1 per m^2): with 0.1 a 30 cm offset costs 0.009 a
    # step and the policies kept 23 to 130 cm off the lane centre; with 1.0 DSAC-T, DACER and DSAC-D kept 4 to
    # 33 cm at 30 000 iterations (docs/results.md, "Crossroads: a larger lateral weight")
    "env_kwargs": {"reward_weights": {"lateral": 1.0}},
    "algorithm": "DSACD",
    "enable_cuda": False,
    "seed": 0,
    "reward_scale": 1.0,
    "vector_env_num": 1,
    "value_func_type": "DIFFUSION",
    "value_func_name": "DiffusionValueNet",
    "value_hidden_sizes": [128, 128],
    "value_hidden_activation": "mish",
    "value_num_steps": 10,
    "value_schedule": "vp",
    "value_beta_min": 0.1,
    "value_beta_max": 10.0,
    # Fixed return normalisation from the reward bounds (returns between about -110, a collision, and -10): the
    # running statistics fed from rewards see the rare -100 penalty as reward spread and set z_std near 400, so
    # the DVN's targets span 1 % of its unit (measured: every evaluation collided; docs/results.md).
    # Scale 10 puts that range on the sample clip (+/- 5). The mean head the actor follows works in these units:
    # at scale 40 it climbed above every possible return (+41 at 60 000 iterations), at 10 it stayed within 9 of
    # the returns in two seeds (docs/results.md, "TD3's critic overestimates too")
    "value_norm_mode": "fixed",
    "value_norm_shift": -60.0,
    "value_norm_scale": 10.0,
    "value_target_statistics": "average",  # target DVNs average the statistics like their parameters
    "value_mean_estimator": "mean_head",
    "value_mean_head_body": "separate",
    "value_mean_head_target": "mean",
    "value_sample_clip": 5.0,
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
    "next_action_policy": "target",
    "target_selection": "lower_mean",
    "bounded_target": False,
    "target_entropy_term": "none",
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

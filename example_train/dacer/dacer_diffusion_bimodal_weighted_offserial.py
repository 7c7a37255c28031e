"""DACER with the weighted-denoising actor on the bimodal bandit (env_id toy_bimodal_bandit): two equally good
actions, a = -0.6 and +0.6; the policy keeps both (docs/results.md, tests/test_dacer.py).

Not the paper's actor: `actor_loss="weighted_denoising"` fits DiffusionNet by its own diffusion loss to candidate
actions weighted by the critic (docs/diffusion.md). With uniform candidates only (actor_candidates 0) the fit's
target is the critic's Boltzmann law over the action box, which suits low-dimensional actions like this one.
About 1.5 minutes on one CPU core. Then:
    python example_run/plot_action_samples.py <results folder> <a DSAC-T folder> --out actions.png
Copy this file and edit KWARGS, or override any key on the command line, e.g. --seed 1.
"""
from gops_dsacd.train import main

KWARGS = {
    "env_id": "toy_bimodal_bandit",
    "algorithm": "DACER",
    "seed": 0,
    "value_func_type": "MLP",
    "value_func_name": "ActionValueDistri",
    "value_hidden_sizes": [128, 128],
    "value_hidden_activation": "gelu",
    "policy_func_type": "DIFFUSION",
    "policy_func_name": "DiffusionNet",
    "policy_hidden_sizes": [64, 64],
    "policy_hidden_activation": "mish",
    "policy_num_steps": 20,
    "actor_loss": "weighted_denoising",
    "actor_candidates": 0,
    "actor_uniform_candidates": 32,
    "actor_weight_temperature": 0.5,
    "value_learning_rate": 3e-3,
    "policy_learning_rate": 1e-2,  # a behaviour-cloning fit leaves its one-Gaussian plateau slowly at 1e-3
    "alpha_learning_rate": 3e-2,
    "delay_alpha_update": 100,
    "max_iteration": 1500,
    "buffer_warm_size": 1000,
    "buffer_max_size": 100_000,
    "replay_batch_size": 128,
    "sample_batch_size": 1,
    "eval_interval": 500,
    "num_eval_episode": 5,
    "log_save_interval": 100,
    "apprfunc_save_interval": 500,
    # the algorithm's defaults, written out so that config.json records them
    "gamma": 0.99,
    "tau": 0.005,
    "delay_update": 2,
    "auto_alpha": True,
    "alpha": 3.0,
    "next_action_policy": "online",
    "explore_noise_scale": 0.1,
    "entropy_num_samples": 200,
    "entropy_num_components": 3,
    "target_entropy_scale": 0.9,
}

if __name__ == "__main__":
    main(KWARGS)

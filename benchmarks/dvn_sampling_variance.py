"""What the DVN's reverse-step noise variance does to the learned return law, exactly and in training.

Part 1 (exact, no training): the 20-step chain with the exact noise predictor of Gaussian data N(0, sd^2) is linear,
so its output std can be propagated in closed form. Applied once, it shows how far one chain shrinks or widens a
law; iterated through the bootstrapped target z0 = r + gamma z' with Gaussian reward noise, it shows where the
spread of a stationary return settles against the true sd_r / sqrt(1 - gamma^2).
Part 2 (training): DSAC-D on toy_mixture_return (the settings of its example script) at horizons 2 and 10 with
each `value_sampling_variance`; the DVN's samples at the start state against the true law: W1, the mass and the
spread of each mode. The truth is gamma^(horizon - 1) (-1 w.p. 0.7, +2 w.p. 0.3), each mode's std 0.1 times the
same factor.

Run: python benchmarks/dvn_sampling_variance.py [--horizons 2 10] [--seeds 0 1] [--max_iteration 4000]
     [--value_num_steps 20 100] [--exact_only] [--out docs/data/dvn_sampling_variance.csv] [--set KEY=VALUE]
"""
from __future__ import annotations

import argparse
import csv
import datetime
import math
import os
import runpy
import sys
import tempfile

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from gops_dsacd.utils.cli import parse_set_overrides  # noqa: E402
from gops_dsacd.utils.config import ConfigError  # noqa: E402
from gops_dsacd.utils.diffusion import SAMPLING_VARIANCES, TWEEDIE_MAX_FACTOR, DiffusionSchedule  # noqa: E402

TOY_SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "example_train", "dsac_d",
                          "dsac_d_diffusion_mixture_return_offserial.py")


# keys each run sets itself (a --set of one would run other settings than its row says)
CONTROLLED = {"value_num_steps": "--value_num_steps",
              "value_sampling_variance": "--variances",
              **{k: "--fixed_norm" for k in ("value_norm_mode", "value_norm_shift", "value_norm_scale")},
              "env_kwargs": "--horizons", "seed": "--seeds", "max_iteration": "--max_iteration",
              "algorithm": "--variances dsact (DSAC-T's Gaussian)"}


def exact_chain_std(schedule: DiffusionSchedule, data_std: float) -> float:
    """Output std of `schedule`'s DDPM chain (its sampling_variance, x0 unclipped) with the exact noise predictor
    of N(0, data_std^2) data, from x_T ~ N(0, 1)."""
    s, var = schedule.double(), 1.0
    for t in range(s.num_steps - 1, -1, -1):
        ab = float(s.alpha_bars[t])
        # exact eps(x_t) = sqrt(1 - ab) x_t / (ab sd^2 + 1 - ab), so x0_hat = g x_t
        g = 1.0 / math.sqrt(ab) - (1.0 - ab) / (math.sqrt(ab) * (ab * data_std ** 2 + 1.0 - ab))
        # "tweedie": Var[x0 | x_t] from the exact slope d eps / d x_t = sqrt(1 - ab) / (ab sd^2 + 1 - ab)
        slope = math.sqrt(1.0 - ab) / (ab * data_std ** 2 + 1.0 - ab)
        factor = min(max(1.0 - math.sqrt(1.0 - ab) * slope, 0.0), TWEEDIE_MAX_FACTOR)
        var_x0 = (1.0 - ab) / ab * factor if s.sampling_variance == "tweedie" else 0.0
        if t == 0:
            return math.sqrt(g * g * var + var_x0)
        c1 = float(s.posterior_mean_coef1[t])
        c = c1 * g + float(s.posterior_mean_coef2[t])
        step_var = {"posterior": float(s.posterior_variance[t]), "beta": float(s.betas[t]),
                    "tweedie": float(s.posterior_variance[t]) + c1 * c1 * var_x0}[s.sampling_variance]
        var = c * c * var + step_var
    raise AssertionError("unreachable")


def bootstrap_fixed_point(schedule: DiffusionSchedule, reward_std: float, gamma: float, rounds: int = 3000) -> float:
    """The return std that repeated targets z0 = r + gamma z' (z' from the exact chain) settle at."""
    sd = reward_std / math.sqrt(1.0 - gamma ** 2)
    for _ in range(rounds):
        sd = exact_chain_std(schedule, math.sqrt(reward_std ** 2 + gamma ** 2 * sd ** 2))
    return sd


def exact_table(num_steps: int, gamma: float) -> list[str]:
    lines = [f"Exact chains (T = {num_steps}, VP schedule; normalised units), gamma = {gamma}",
             "| sampling_variance | one chain, data std 0.05 / 0.1 / 0.3 / 1.0 | bootstrap fixed point, reward std "
             "0.01 / 0.03 / 0.1 (true: " + " / ".join(f"{r / math.sqrt(1 - gamma ** 2):.3f}"
                                                       for r in (0.01, 0.03, 0.1)) + ") |", "| --- | --- | --- |"]
    for var in SAMPLING_VARIANCES:
        s = DiffusionSchedule(num_steps, sampling_variance=var)
        one = " / ".join(f"{exact_chain_std(s, sd):.3f}" for sd in (0.05, 0.1, 0.3, 1.0))
        fix = " / ".join(f"{bootstrap_fixed_point(s, r, gamma):.3f}" for r in (0.01, 0.03, 0.1))
        lines.append(f"| {var} | {one} | {fix} |")
    return lines


def train_and_compare(horizon: int, variance: str, seed: int, max_iteration: int, folder: str,
                      value_num_steps: int = 20, fixed_norm: tuple[float, float] | None = None,
                      overrides: dict | None = None) -> dict:
    from gops_dsacd.create_pkg.create_env import create_env
    from gops_dsacd.train import train
    from gops_dsacd.utils.policy_runner import load_policy
    from gops_dsacd.utils.return_distribution import critic_return_samples, pick_twin, wasserstein1
    toy = runpy.run_path(TOY_SCRIPT)["KWARGS"]  # the example script's settings, read as learning.py reads them

    gamma = 0.99
    norm = {} if fixed_norm is None else {"value_norm_mode": "fixed", "value_norm_shift": fixed_norm[0],
                                          "value_norm_scale": fixed_norm[1]}
    dvn = {"value_sampling_variance": variance, "value_num_steps": value_num_steps, **norm}
    net = dvn if variance != "dsact" else {
        # DSAC-T's Gaussian return, trained the same way (tests/test_dsac_d.py's comparison)
        "algorithm": "DSACT", "policy_func_type": "MLP", "policy_func_name": "StochaPolicy",
        "value_func_type": "MLP", "value_func_name": "ActionValueDistri", "value_hidden_activation": "gelu",
        "policy_hidden_activation": "gelu"}
    drop = () if variance != "dsact" else ("value_num_steps", "policy_num_steps")
    base = {k: v for k, v in toy.items() if k not in drop}
    extra = {} if variance == "dsact" else dict(overrides or {})  # DVN options: not for DSAC-T's Gaussian
    kwargs = {**base, **net, **extra, "env_kwargs": {"horizon": horizon}, "seed": seed, "max_iteration": max_iteration,
              "save_folder": folder, "progress_bar": False,
              "eval_interval": max_iteration, "apprfunc_save_interval": max_iteration,
              "log_save_interval": max_iteration}
    train(kwargs)
    env = create_env(env_id="toy_mixture_return", env_kwargs={"horizon": horizon})
    truth = env.unwrapped.sample_returns(20000, np.random.default_rng(0), gamma)
    _, alg, _ = load_policy(folder, "last")
    obs, _ = env.reset(seed=0)
    with torch.no_grad():  # the gain of the twin critic_return_samples draws from (DSAC-T's Gaussian has none)
        sampled = pick_twin(alg.networks, torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1), torch.zeros(1, 1))
    gain = getattr(sampled, "statistics", dict)().get("spread_gain", float("nan"))
    z, _ = critic_return_samples(alg.networks, obs, np.zeros(1), 4000, seed=1)
    f = gamma ** (horizon - 1)
    split = 0.5 * f  # halfway between the modes -f and 2 f
    low, t_low = z < split, truth < split
    return dict(horizon=horizon, sampling_variance=variance, value_num_steps=value_num_steps, seed=seed,
                iterations=max_iteration, settings=" ".join(f"{k}={v}" for k, v in sorted(extra.items())),
                w1=wasserstein1(z, truth), low_mass=float(low.mean()), true_low_mass=float(t_low.mean()),
                low_median=float(np.median(z[low])) if low.any() else float("nan"),
                high_median=float(np.median(z[~low])) if (~low).any() else float("nan"),
                low_std=float(z[low].std()) if low.sum() > 1 else float("nan"),
                high_std=float(z[~low].std()) if (~low).sum() > 1 else float("nan"),
                true_mode_std=0.1 * f,
                spread_gain=gain)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[2, 10])
    ap.add_argument("--variances", nargs="+", default=list(SAMPLING_VARIANCES),
                    choices=(*SAMPLING_VARIANCES, "dsact"), help="'dsact': DSAC-T's Gaussian critic instead, as a "
                    "baseline")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--max_iteration", type=int, default=4000)
    ap.add_argument("--value_num_steps", type=int, nargs="+", default=[20], help="DVN chain lengths T to train")
    ap.add_argument("--fixed_norm", type=float, nargs=2, default=None, metavar=("SHIFT", "SCALE"),
                    help="the DVN's fixed normalisation instead of the running reward-fed statistics")
    ap.add_argument("--exact_only", action="store_true", help="part 1 only (a second)")
    ap.add_argument("--out", default=None, help="CSV of the training rows")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a further key for every DVN run (repeatable), e.g. --set value_spread_calibration=True")
    a = ap.parse_args(argv)
    try:
        overrides = parse_set_overrides(a.set, CONTROLLED)
    except ConfigError as e:
        ap.error(str(e))
    print(f"# {datetime.datetime.now().isoformat(timespec='seconds')}, torch {torch.__version__}, "
          f"threads {torch.get_num_threads()}")
    for T in sorted({20, *a.value_num_steps}):
        print("\n".join(exact_table(T, 0.99)), flush=True)
    if a.exact_only:
        return
    rows = []
    print("\n| horizon | T | sampling_variance | seed | W1 | low-mode mass (true) | mode medians | mode stds (true) | "
          "spread gain (value_spread_calibration) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for h in a.horizons:
            for T in a.value_num_steps:
                for seed in a.seeds:
                    for var in a.variances:
                        r = train_and_compare(h, var, seed, a.max_iteration,
                                              os.path.join(tmp, f"h{h}_T{T}_{var}_s{seed}"), T, a.fixed_norm,
                                              overrides)
                        rows.append(r)
                        print(f"| {h} | {T} | {var} | {seed} | {r['w1']:.3f} | {r['low_mass']:.3f} "
                              f"({r['true_low_mass']:.3f}) | {r['low_median']:.3f} / {r['high_median']:.3f} | "
                              f"{r['low_std']:.3f} / {r['high_std']:.3f} ({r['true_mode_std']:.3f}) | "
                              f"{r['spread_gain']:.3f} |", flush=True)
    if a.out:
        with open(a.out, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


if __name__ == "__main__":
    main()

"""Fresh episodes of a policy trained on either vehicle scenario: randomised starts (and, on the crossroads, drawn
styles) from seeds 50 000 onwards by default (above those training and evaluation reset with: analysis.FRESH_SEED);
return, collisions, off road, and the steady-state lateral error (mean |lateral offset| after --transient seconds,
over the runs without a collision or an off-road exit; on the static obstacle it includes the pass itself).

    python example_run/evaluate_vehicle_episodes.py results/veh_meeting_crossroad/DSACD_<time>_s<seed> --episodes 90
    python example_run/evaluate_vehicle_episodes.py <folder> --iteration last --stochastic
    python example_run/evaluate_vehicle_episodes.py <folder> --env_kwargs '{obstacle_offset_range: [-0.6, 0.6]}'

--env_kwargs (a YAML mapping) changes the scenario's keyword arguments for these episodes only, over those the
policy was trained with (config.json's env_kwargs): starts, styles or weights the training did not see. A mapping
value is merged key by key: `{reward_weights: {speed: 0.1}}` keeps the other trained reward_weights; any other
value replaces the trained one.

Writes <folder>/fresh_<network>_<deterministic|stochastic>.csv (one row per episode; with --env_kwargs,
fresh_<network>_<mode>_env<8 hex digits of the override>.csv; with a --seed other than the default, _seed<N>
before .csv) unless --out names a file.
<network> is the loaded .pkl's name: apprfunc_<iteration>, or apprfunc_<iteration>_opt for the best one.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
from typing import Any

from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.env.env_vehicle import analysis
from gops_dsacd.utils.cli import (HelpWithDefaults, add_plugins_argument, check_out, env_seed, parse_value,
                                  run_cli)
from gops_dsacd.utils.config import ConfigError, validate_config
from gops_dsacd.utils.policy_runner import load_policy, network_notes

ENV_IDS = ("veh_meeting_static_obstacle", "veh_meeting_crossroad")


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=HelpWithDefaults)
    p.add_argument("folder", help="results folder with config.json and apprfunc/")
    add_plugins_argument(p)
    p.add_argument("--iteration", default="best",
                   help='saved networks: "best" (default), "last" or an iteration number (apprfunc/apprfunc_<it>.pkl)')
    p.add_argument("--episodes", type=int, default=100, help="episodes from the env's random starts")
    p.add_argument("--stochastic", action="store_true",
                   help="act(deterministic=False): a Gaussian policy samples; a diffusion policy adds the "
                        "training-time exploration noise to its chain (which samples in either mode)")
    p.add_argument("--seed", type=env_seed, default=analysis.FRESH_SEED, help="first episode seed")
    p.add_argument("--transient", type=float, default=3.0, help="seconds left out of the steady-state error")
    p.add_argument("--out", default=None, help="CSV path")
    p.add_argument("--env_kwargs", default=None,
                   help="YAML mapping of env keyword arguments over the trained ones, for these episodes only (a "
                        "mapping such as reward_weights is updated key by key)")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error(f"--episodes {a.episodes}: allowed: an integer >= 1")
    if not a.transient >= 0.0:
        p.error(f"--transient {a.transient}: allowed: a number of seconds >= 0")
    override = parse_env_kwargs(p, a.env_kwargs)
    check_out(p, a.out, "file")  # before the episodes
    args, alg, path = load_policy(a.folder, a.iteration)
    if args["env_id"] not in ENV_IDS:
        raise SystemExit(f"{a.folder} was trained on env_id={args['env_id']!r}; allowed: {', '.join(ENV_IDS)}")
    for note in network_notes(a.folder, a.iteration, path):
        print(note)
    env_kwargs = over_trained(args.get("env_kwargs") or {}, override)
    try:
        env = create_env(**{**args, "env_kwargs": env_kwargs, "reward_scale": 1.0, "render_mode": None})
    except (TypeError, ValueError) as e:  # an unknown keyword or a bad value, named by the env
        raise SystemExit(f"--env_kwargs {a.env_kwargs}: {e}") from None
    analysis.check_transient(env, a.transient)
    result = analysis.fresh_episodes(env, analysis.network_policy(alg.networks, not a.stochastic), a.episodes, a.seed,
                                     a.transient)
    mode = "stochastic" if a.stochastic else "deterministic"
    name = os.path.splitext(os.path.basename(path))[0]
    # one file per env_kwargs override: a second override must not overwrite the first's rows
    tag = "_env" + hashlib.sha1(json.dumps(override, sort_keys=True).encode()).hexdigest()[:8] if override else ""
    seed = f"_seed{a.seed}" if a.seed != analysis.FRESH_SEED else ""  # other seeds' rows stay beside these
    out = a.out or os.path.join(a.folder, f"fresh_{name}_{mode}{tag}{seed}.csv")
    analysis.write_csv(out, ["seed", "return", "steps", "collision", "off_road", "steady_lateral_error_cm"],
                       [[a.seed + k, r["return"], len(r["rew"]), int(r["collision"]), int(r["off_road"]),
                         100.0 * lat]
                        for k, (r, lat) in enumerate(zip(result["runs"], result["steady_lateral_errors"]))])
    where = f" with env_kwargs {override}" if override else ""
    lateral = result["steady_lateral_error_cm"]
    lateral_text = (f"{lateral:.1f} cm (after {a.transient:g} s)" if math.isfinite(lateral) else
                    f"none (no episode ran past {a.transient:g} s without a collision or leaving the road)")
    print(f"{args['algorithm']} ({name}), {a.episodes} fresh {mode} episodes from seed {a.seed}{where}: return "
          f"{result['mean_return']:.1f} +- {result['std_return']:.1f}, collisions {result['collisions']}, "
          f"off road {result['off_road']}, steady-state lateral error {lateral_text}; {out}")
    return result


def over_trained(trained: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """The trained env_kwargs with the override on top; a mapping value (reward_weights, style_probs) is updated
    key by key, so that {reward_weights: {speed: 0}} keeps the other weights the run was trained with (replacing
    the mapping gave the env's current table for them)."""
    out = dict(trained)
    for key, value in override.items():
        base = out.get(key)
        out[key] = {**base, **value} if isinstance(value, dict) and isinstance(base, dict) else value
    return out


def parse_env_kwargs(p: argparse.ArgumentParser, text: str | None) -> dict[str, Any]:
    """--env_kwargs as a dict ({} when not given), parsed and checked as training's --env_kwargs is."""
    if text is None:
        return {}
    try:
        return validate_config({"env_kwargs": parse_value("env_kwargs", text)})["env_kwargs"]
    except ConfigError as e:
        p.error(str(e))


if __name__ == "__main__":
    run_cli(main)

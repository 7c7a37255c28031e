"""Fresh episodes of a policy trained on either vehicle scenario: randomised starts (and, on the crossroads, drawn
styles) from seeds 50 000 onwards by default (above those training and evaluation reset with: analysis.FRESH_SEED);
return, collisions, off road, stalls (the env's `stalled` flag: the ego below stall_speed, 1 m/s, for stall_time,
0.5 s), and the steady-state lateral error (mean |lateral offset| after --transient seconds, over the runs without a
collision, an off-road exit or a stall; on the static obstacle it includes the pass itself).

    python example_run/evaluate_vehicle_episodes.py results/veh_meeting_crossroad/DSACD_<time>_s<seed> --episodes 90
    python example_run/evaluate_vehicle_episodes.py <folder> --iteration last --stochastic
    python example_run/evaluate_vehicle_episodes.py <folder> --env_kwargs '{obstacle_offset_range: [-0.6, 0.6]}'

--env_kwargs (a YAML mapping) changes the scenario's keyword arguments for these episodes only, over those the
policy was trained with (config.json's env_kwargs): starts, styles or weights the training did not see. A mapping
value is merged key by key: `{reward_weights: {speed: 0.1}}` keeps the other trained reward_weights; any other
value replaces the trained one; null drops a key (the env's default). A box change (steer_max, accel_max) is said:
the policy's [-1, 1] actions map onto the new box. --max_episode_steps sets the episode length.

Writes <folder>/fresh_<network>_<deterministic|stochastic>.csv (one row per episode; with --env_kwargs,
fresh_<network>_<mode>_env<8 hex digits of the override>.csv, also for --max_episode_steps; with a --seed other than the default, _seed<N>
before .csv) unless --out names a file.
<network> is the loaded .pkl's name: apprfunc_<iteration>, or apprfunc_<iteration>_opt for the best one.

`--iteration all` runs every saved network through the same episodes and writes one row per network (iteration,
mean and std of the return, collisions, off-road exits, stalls, steady-state lateral error, the evaluation return
logged at that iteration) to <folder>/fresh_all_<mode>.csv (the same suffixes), then names the network of the
highest mean return among those without a collision, an off-road exit or a stall (`--rank lateral_error`: of the
smallest steady-state lateral error, for a controller judged by its tracking). The training's best network may be one that collides:
by its evaluation return over a few episodes (the rule before 2026-12-25), or by the fewest failures over episodes
too few to show a rare collision (docs/results.md, the crossroads sections).

    python example_run/evaluate_vehicle_episodes.py <folder> --iteration all --episodes 90
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
from typing import Any

import numpy as np

from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.env.env_vehicle import analysis
from gops_dsacd.utils.cli import (HelpWithDefaults, add_plugins_argument, check_out, env_seed,
                                  merge_env_kwargs, parse_value, run_cli)
from gops_dsacd.utils.config import ConfigError, validate_config
from gops_dsacd.utils.policy_runner import (evaluation_returns, find_apprfunc, load_networks, load_policy, network_notes,
                                            saved_iterations)

ENV_IDS = ("veh_meeting_static_obstacle", "veh_meeting_crossroad")


RANKS = ("return", "lateral_error")  # --rank: what names the best clean network of --iteration all


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=HelpWithDefaults)
    p.add_argument("folder", help="results folder with config.json and apprfunc/")
    add_plugins_argument(p)
    p.add_argument("--iteration", default="best",
                   help='saved networks: "best" (default), "last", an iteration number (apprfunc/apprfunc_<it>.pkl) '
                        'or "all" (every saved network, one row each)')
    p.add_argument("--rank", choices=RANKS, default="return",
                   help="with --iteration all: name the network of the highest mean return, or of the smallest "
                        "steady-state lateral error, among those without a collision, an off-road exit or a stall")
    p.add_argument("--episodes", type=int, default=100, help="episodes from the env's random starts")
    p.add_argument("--stochastic", action="store_true",
                   help="act(deterministic=False): a Gaussian policy samples; a diffusion policy adds the "
                        "training-time exploration noise to its chain (which samples in either mode)")
    p.add_argument("--seed", type=env_seed, default=analysis.FRESH_SEED, help="first episode seed")
    p.add_argument("--transient", type=float, default=3.0, help="seconds left out of the steady-state error")
    p.add_argument("--out", default=None, help="CSV path (default: <folder>/fresh_<network>_<mode>.csv, with "
                   "_env<hash> for env overrides and _seed<N> for another --seed)")
    p.add_argument("--max_episode_steps", type=int, default=None,
                   help="episode length in steps for these episodes (default: the run's)")
    p.add_argument("--env_kwargs", default=None,
                   help="YAML mapping of env keyword arguments over the trained ones, for these episodes only (a "
                        "mapping such as reward_weights is updated key by key)")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error(f"--episodes {a.episodes}: allowed: an integer >= 1")
    if not a.transient >= 0.0:
        p.error(f"--transient {a.transient}: allowed: a number of seconds >= 0")
    if a.max_episode_steps is not None and a.max_episode_steps < 1:
        p.error(f"--max_episode_steps {a.max_episode_steps}: allowed: an integer >= 1")
    override = parse_env_kwargs(p, a.env_kwargs)
    if a.iteration not in ("best", "last", "all") and not a.iteration.isdigit():
        p.error(f"--iteration {a.iteration}: allowed: best, last, all or a saved iteration number")
    if a.rank != "return" and a.iteration != "all":
        p.error(f"--rank {a.rank} with --iteration {a.iteration}: allowed only with --iteration all (one network "
                f"has nothing to rank)")
    check_out(p, a.out, "file")  # before the episodes
    args, alg, path = load_policy(a.folder, "last" if a.iteration == "all" else a.iteration)
    if args["env_id"] not in ENV_IDS:
        raise SystemExit(f"{a.folder} was trained on env_id={args['env_id']!r}; allowed: {', '.join(ENV_IDS)}")
    if a.iteration != "all":
        for note in network_notes(a.folder, a.iteration, path):
            print(note)
    trained = args.get("env_kwargs") or {}
    env_kwargs = over_trained(trained, override)
    if a.max_episode_steps is not None:
        args["max_episode_steps"] = a.max_episode_steps
    try:
        env = create_env(**{**args, "env_kwargs": env_kwargs, "reward_scale": 1.0, "render_mode": None})
    except (TypeError, ValueError) as e:  # an unknown keyword or a bad value, named by the env
        raise SystemExit(f"--env_kwargs {a.env_kwargs}: {str(e).splitlines()[0]}"
                         f"{_merged_entries(trained, override)}") from None
    if override:
        trained_env = create_env(**{**args, "reward_scale": 1.0, "render_mode": None})
        note = action_box_note(trained_env, env)
        trained_env.close()
        if note:
            print(note)
    analysis.check_transient(env, a.transient)
    mode = "stochastic" if a.stochastic else "deterministic"
    # one file per env_kwargs override: a second override must not overwrite the first's rows
    changed = {**override, **({} if a.max_episode_steps is None else {"max_episode_steps": a.max_episode_steps})}
    tag = "_env" + hashlib.sha1(json.dumps(changed, sort_keys=True).encode()).hexdigest()[:8] if changed else ""
    seed = f"_seed{a.seed}" if a.seed != analysis.FRESH_SEED else ""  # other seeds' rows stay beside these
    policy = analysis.network_policy(alg.networks, not a.stochastic)
    if a.iteration == "all":
        return _all_networks(a, env, alg, policy, a.out or os.path.join(a.folder, f"fresh_all_{mode}{tag}{seed}.csv"))
    result = analysis.fresh_episodes(env, policy, a.episodes, a.seed, a.transient)
    name = os.path.splitext(os.path.basename(path))[0]
    out = a.out or os.path.join(a.folder, f"fresh_{name}_{mode}{tag}{seed}.csv")
    analysis.write_csv(out, ["seed", "return", "steps", "collision", "off_road", "stalled",
                             "steady_lateral_error_cm"],
                       [[a.seed + k, r["return"], len(r["rew"]), int(r["collision"]), int(r["off_road"]),
                         int(r["stalled"]), 100.0 * lat]
                        for k, (r, lat) in enumerate(zip(result["runs"], result["steady_lateral_errors"]))])
    where = (f" with env_kwargs {override}" if override else "") + (
        f" of at most {a.max_episode_steps} steps" if a.max_episode_steps is not None else "")
    lateral = result["steady_lateral_error_cm"]
    lateral_text = (f"{lateral:.1f} cm (after {a.transient:g} s)" if math.isfinite(lateral) else
                    f"none (no episode ran past {a.transient:g} s without a collision, leaving the road or "
                    f"stalling)")
    print(f"{args['algorithm']} ({name}), {a.episodes} fresh {mode} episodes from seed {a.seed}{where}: return "
          f"{result['mean_return']:.1f} +- {result['std_return']:.1f}, collisions {result['collisions']}, "
          f"off road {result['off_road']}, stalled {result['stalled']}, steady-state lateral error {lateral_text}; "
          f"{out}")
    return result


def _all_networks(a: argparse.Namespace, env: Any, alg: Any, policy: Any, out: str) -> dict:
    """Every saved network through the same fresh episodes, one row each, and the best one that neither collided,
    left the road nor stalled (`clean_best`)."""
    tar = evaluation_returns(a.folder)
    rows = []
    for it in saved_iterations(a.folder):
        load_networks(alg.networks, find_apprfunc(a.folder, it))
        alg.networks.eval()
        r = analysis.fresh_episodes(env, policy, a.episodes, a.seed, a.transient)
        rows.append({"iteration": it, "mean_return": r["mean_return"], "std_return": r["std_return"],
                     "collisions": r["collisions"], "off_road": r["off_road"], "stalled": r["stalled"],
                     "steady_lateral_error_cm": r["steady_lateral_error_cm"], "evaluation_return": tar.get(it, "")})
        print(f"{it}: return {r['mean_return']:.1f} +- {r['std_return']:.1f}, collisions {r['collisions']}, off road "
              f"{r['off_road']}, stalled {r['stalled']}, steady-state lateral error {_cm(r['steady_lateral_error_cm'])}", flush=True)
    env.close()
    header = list(rows[0])
    analysis.write_csv(out, header, [[row[k] for k in header] for row in rows])
    clean = [row for row in rows if is_clean(row)]
    mode = "stochastic" if a.stochastic else "deterministic"
    pick = clean_best(rows, a.rank)
    if pick is not None:
        measure = "the highest return" if a.rank == "return" else "the smallest steady-state lateral error"
        verdict = (f"{measure} without a collision, an off-road exit or a stall: iteration {pick['iteration']} "
                   f"({pick['mean_return']:.1f}, {_cm(pick['steady_lateral_error_cm'])}; "
                   f"--iteration {pick['iteration']})")
    else:
        verdict = ("none ran all of them without a collision, an off-road exit or a stall" if not clean else
                   f"none of those ran past --transient {a.transient:g} s, so none has a lateral error")
    print(f"{len(rows)} saved networks, {a.episodes} fresh {mode} episodes each from seed {a.seed}; {len(clean)} "
          f"without a collision, an off-road exit or a stall; {verdict}; table in {out}")
    return {"rows": rows, "clean_best": pick, "out": out}


def is_clean(row: dict[str, Any]) -> bool:
    """No episode of the row collided, left the road or stalled (the ego below the env's stall_speed for its
    stall_time: a policy that stops in the road can return well and track closely, since the error clips bound
    what standing costs). A row without a stall count (an older table) counts as none."""
    return row["collisions"] == 0 and row["off_road"] == 0 and row.get("stalled", 0) == 0


def clean_best(rows: list[dict[str, Any]], rank: str = "return") -> dict[str, Any] | None:
    """The row without a collision, an off-road exit or a stall (`is_clean`) of the highest mean return (rank
    "return") or of the smallest finite steady-state lateral error, ties to the higher return ("lateral_error");
    None where no row qualifies. The return does not rank by tracking on the crossroads: a 1.8 cm network lost to
    a 15.6 cm one by return (and stalls in 27 of 90 episodes, docs/results.md)."""
    if rank not in RANKS:
        raise ValueError(f"rank={rank!r}; allowed: {', '.join(RANKS)}")
    clean = [row for row in rows if is_clean(row)]
    if rank == "lateral_error":
        clean = [row for row in clean if math.isfinite(row["steady_lateral_error_cm"])]
        return min(clean, key=lambda row: (row["steady_lateral_error_cm"], -row["mean_return"]), default=None)
    return max(clean, key=lambda row: row["mean_return"], default=None)


def _cm(value: float) -> str:
    return f"{value:.1f} cm" if math.isfinite(value) else "none"


def over_trained(trained: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """The trained env_kwargs with the override on top, as training's --env_kwargs goes over a script's
    (cli.merge_env_kwargs): {reward_weights: {speed: 0}} keeps the other weights the run was trained with
    (replacing the mapping gave the env's current table for them); null drops a key."""
    return merge_env_kwargs(trained, override)


def _merged_entries(trained: dict[str, Any], override: dict[str, Any]) -> str:
    """' (style_probs was merged entry by entry with the trained {...})' for the mappings an error may be about."""
    merged = [f"{k} was merged entry by entry with the trained {trained[k]}" for k, v in override.items()
              if isinstance(v, dict) and isinstance(trained.get(k), dict)]
    return f" ({'; '.join(merged)}: give every entry, or null for one to drop)" if merged else ""


def action_box_note(trained_env: Any, env: Any) -> str:
    """A note where the override moves the action box (steer_max, accel_max): the policy acts in [-1, 1], which
    the env scales to its own box, so its commands in the env's units scale with the box."""
    old, new = trained_env.unwrapped.action_space, env.unwrapped.action_space
    if np.array_equal(old.low, new.low) and np.array_equal(old.high, new.high):
        return ""
    return (f"note: the action box is low [{_fmt(new.low)}], high [{_fmt(new.high)}] here against the trained "
            f"low [{_fmt(old.low)}], high [{_fmt(old.high)}]: the policy's actions in [-1, 1] map onto the new box, so its "
            "commands in the env's units (rad, m/s^2) scale with it; this is another controller, not the trained one "
            "under other actuator limits")


def _fmt(values: Any) -> str:
    return ", ".join(f"{v:g}" for v in np.asarray(values, dtype=float))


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

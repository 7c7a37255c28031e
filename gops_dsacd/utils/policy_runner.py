"""Run a trained policy from a results folder: config.json rebuilds the networks, an apprfunc .pkl fills them."""
from __future__ import annotations

import csv
import glob
import os
import re
from typing import Any

import numpy as np
import torch

from gops_dsacd.create_pkg.create_alg import create_alg
from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.trainer.evaluator.evaluator import EVAL_SEED_OFFSET, run_episode
from gops_dsacd.utils.common import env_action
from gops_dsacd.utils.init_args import load_config
from gops_dsacd.utils.plot import plot_episode_returns, plot_series


def _numbered(files: list[str]) -> dict[int, str]:
    """iteration -> path of the numbered apprfunc_<it>.pkl among files (the best network's _opt left out)."""
    return {int(m.group(1)): f for f in files if (m := re.search(r"apprfunc_(\d+)\.pkl$", f))}


def _bests(files: list[str]) -> dict[int, str]:
    """iteration -> path of the best network's apprfunc_<it>_opt.pkl among files."""
    return {int(m.group(1)): f for f in files if (m := re.search(r"apprfunc_(\d+)_opt\.pkl$", f))}


def saved_iterations(folder: str) -> list[int]:
    """The iterations with saved networks in apprfunc/, ascending: the numbered apprfunc_<it>.pkl files and the best
    network's apprfunc_<it>_opt.pkl (an evaluation between two save intervals leaves only that one;
    `find_apprfunc(folder, it)` takes it there)."""
    files = glob.glob(os.path.join(folder, "apprfunc", "apprfunc_*.pkl"))
    return sorted(set(_numbered(files)) | set(_bests(files)))


def find_apprfunc(folder: str, iteration: str | int = "best") -> str:
    """The .pkl of `iteration`: a number (apprfunc_<n>.pkl, or where only the best file of n is left,
    apprfunc_<n>_opt.pkl: the same networks), "best" (the *_opt.pkl; of the highest iteration if a crash between
    writing a new best file and deleting the old left two) or "last"."""
    files = glob.glob(os.path.join(folder, "apprfunc", "apprfunc_*.pkl"))
    if not files:
        raise FileNotFoundError(f"no apprfunc/apprfunc_*.pkl in {folder!r}")
    if iteration == "best":
        best = _bests(files)
        if best:
            return best[max(best)]
        iteration = "last"
    numbered = _numbered(files)
    if iteration == "last":
        if not numbered:
            raise FileNotFoundError(f"no numbered apprfunc_<iteration>.pkl in {folder!r} (only the best network, "
                                    f"{os.path.basename(files[0])}); use iteration 'best'")
        return numbered[max(numbered)]
    if not str(iteration).lstrip("-").isdigit():
        raise ValueError(f"iteration={iteration!r}; allowed: 'best', 'last' or a saved iteration number "
                         f"({', '.join(map(str, sorted(numbered)))})")
    if int(iteration) not in numbered:
        bests = _bests(files)
        if int(iteration) in bests:  # the best file of that iteration holds its networks (iteration 0's, say)
            return bests[int(iteration)]
        raise FileNotFoundError(f"no apprfunc_{iteration}.pkl in {folder!r}; saved iterations: {sorted(numbered)}"
                                + (f" (and the best networks, of iteration {max(bests)}: 'best')" if bests else ""))
    return numbered[int(iteration)]


def evaluation_returns(folder: str) -> dict[int, float]:
    """The evaluation return (TAR) logged at each iteration, from the run's evaluation.csv ({} without one)."""
    path = os.path.join(folder, "evaluation.csv")
    if not os.path.exists(path):
        return {}
    with open(path, newline="") as f:
        return {int(float(r["iteration"])): float(r["TAR"]) for r in csv.DictReader(f)}


def load_policy(folder: str, iteration: str | int = "best") -> tuple[dict[str, Any], Any, str]:
    """(config, algorithm with loaded networks in eval mode, path of the .pkl). The networks run eagerly on the
    CPU: the training run's torch.compile switches (*_compile_chain, value_compile_loss) would cost minutes of
    compilation before the first batch of critic or action samples, for the same numbers."""
    args = load_config(folder)
    args["enable_cuda"] = False
    args.update({k: False for k in args if k.endswith("_compile_chain") or k == "value_compile_loss"})
    alg = create_alg(**args)
    path = find_apprfunc(folder, iteration)
    load_networks(alg.networks, path)
    alg.networks.eval()
    return args, alg, path


def evaluation_mode(config: dict[str, Any], deterministic: bool | None) -> bool:
    """deterministic, or where None the mode the run evaluated in (its eval_deterministic)."""
    return bool(config.get("eval_deterministic", True)) if deterministic is None else deterministic


def load_networks(networks: torch.nn.Module, path: str) -> None:
    """Fill `networks` from an apprfunc .pkl; a damaged or foreign file stops with a message that names it."""
    try:
        state = torch.load(path, map_location="cpu")
    except Exception as exc:  # noqa: BLE001 - torch.load raises OSError, RuntimeError, EOFError or pickle errors
        raise ValueError(f"{path} cannot be read as saved networks ({type(exc).__name__}: {exc}); it is damaged "
                         "or not an apprfunc file: pick another --iteration") from None
    networks.load_state_dict(state)


def network_notes(folder: str, iteration: str | int, path: str) -> list[str]:
    """What a user should know about the networks `iteration` resolved to: "best" without a best file, or a best
    evaluation at iteration 0 (the untrained networks)."""
    notes, name = [], os.path.basename(path)
    if iteration == "best" and not name.endswith("_opt.pkl"):
        notes.append(f"no best-network file (apprfunc_*_opt.pkl) in {folder}: {name}, the newest saved networks, "
                     "are used")
    start = _warm_start(folder)  # iteration 0 holds the loaded networks of a warm-started run, not untrained ones
    what = f"the networks loaded from ini_network_dir ({start}), not trained in this run" if start else \
        "the untrained networks"
    if name == "apprfunc_0_opt.pkl":
        later = [it for it in saved_iterations(folder) if it > 0]
        notes.append(f"the best evaluation was at iteration 0: these are {what}"
                     + (" (--iteration last runs the newest saved ones)" if later else ""))
    elif name == "apprfunc_0.pkl":  # e.g. a run stopped in its warm-up: nothing trained, nothing evaluated
        notes.append(f"these are the networks of iteration 0, before any training: {what}")
    return notes


def _warm_start(folder: str) -> str | None:
    """The run's ini_network_dir (config.json), None where it has none or the file cannot be read."""
    try:
        return load_config(folder).get("ini_network_dir") or None
    except (OSError, ValueError):
        return None


def _write_csv(path: str, header: list[str], rows: np.ndarray | list[list[Any]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows if isinstance(rows, list) else np.atleast_2d(rows).tolist())  # lists keep their ints


def save_gif(frames: list[np.ndarray], path: str, fps: int = 30) -> str:
    from PIL import Image

    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def observation_columns(env: Any, width: int) -> list[str]:
    """The env's own names for its observation entries (an `observation_names` attribute of the unwrapped env, as
    the vehicle envs have) where it has one name per entry, else obs_0, obs_1, ..."""
    names = getattr(getattr(env, "unwrapped", env), "observation_names", None)
    if names is not None and len(names) == width and len(set(map(str, names))) == width:
        return [str(n) for n in names]
    return [f"obs_{i}" for i in range(width)]


def run_policy(folder: str, iteration: str | int = "best", episodes: int = 5, deterministic: bool | None = None,
               out_dir: str | None = None, video: bool = False, seed: int | None = None) -> dict[str, Any]:
    """Run `episodes` episodes and write returns, per-episode state and action CSVs and plots (and a GIF).
    `deterministic` None: the run's own eval_deterministic, as its evaluations ran."""
    args, alg, path = load_policy(folder, iteration)
    deterministic = evaluation_mode(args, deterministic)
    # stochastic runs and other seeds get their own folder: they must not overwrite the default run's files
    out_dir = out_dir or os.path.join(folder, "run_" + os.path.splitext(os.path.basename(path))[0]
                                      + ("" if deterministic else "_stochastic")
                                      + ("" if seed is None else f"_seed{seed}"))
    os.makedirs(out_dir, exist_ok=True)
    # a rerun with fewer episodes or without --video must not leave the earlier run's files beside its returns,
    # nor a rerun that fails part way the earlier returns beside its own first episodes
    for stale in glob.glob(os.path.join(out_dir, "*")):
        if re.fullmatch(r"episode_\d+(_states\.csv|_actions\.csv|\.gif)|returns\.(csv|png)", os.path.basename(stale)):
            os.remove(stale)
    returns, notes = [], network_notes(folder, iteration, path)
    env_args = {**args, "reward_scale": 1.0}
    try:
        env = create_env(**{**env_args, "render_mode": "rgb_array" if video else None})
    except ValueError as exc:  # an env that cannot draw refuses the render mode: run it without the video
        if not video or "render_mode" not in str(exc):
            raise
        notes.append(f"no video: {exc}")
        video = False
        env = create_env(**{**env_args, "render_mode": None})
    base_seed = (args.get("seed", 0) if seed is None else seed) + EVAL_SEED_OFFSET
    # A diffusion policy's chain samples even in deterministic mode. Without `seed` the chain is seeded as the serial
    # trainer seeds the evaluation of this network's iteration, so its evaluation.csv episodes come out again.
    trained = re.search(r"apprfunc_(\d+)(?:_opt)?\.pkl$", path)
    torch.manual_seed(base_seed if seed is not None or trained is None
                      else int(args.get("seed", 0)) * 2 ** 32 + int(trained.group(1)))
    for k in range(episodes):
        rng = torch.get_rng_state()
        try:
            ep = run_episode(env, alg.networks, deterministic, base_seed + k, record_frames=video and k == 0)
        except Exception as exc:  # noqa: BLE001 - a missing OpenGL renderer must not lose the run
            if not video:
                raise
            notes.append(f"no video: rendering failed ({type(exc).__name__}: {exc})")
            video = False
            torch.set_rng_state(rng)  # the failed try drew chain noise: the episode is the one without --video
            ep = run_episode(env, alg.networks, deterministic, base_seed + k)
        returns.append(float(ep["rew"].sum()))
        obs_cols = observation_columns(env, ep["obs"].shape[1])
        act_cols = [f"act_{i}" for i in range(ep["act"].shape[1])]  # the networks' actions, in [-1, 1]
        env_act = env_action(ep["act"], np.asarray(args["action_low_limit"]),
                             np.asarray(args["action_high_limit"]))  # what the env received (its units)
        _write_csv(os.path.join(out_dir, f"episode_{k}_states.csv"), obs_cols, ep["obs"])
        _write_csv(os.path.join(out_dir, f"episode_{k}_actions.csv"),
                   act_cols + [f"env_act_{i}" for i in range(env_act.shape[1])] + ["reward"],
                   np.column_stack([ep["act"], env_act, ep["rew"]]))
        if k == 0:
            plot_series(ep["obs"].T, obs_cols, os.path.join(out_dir, "states.png"), "step",
                        "observation (as the networks see it)",
                        f"{args['algorithm']} on {args['env_id']}: states of episode 0")
            plot_series(ep["act"].T, act_cols, os.path.join(out_dir, "actions.png"), "step", "action in [-1, 1]",
                        f"{args['algorithm']} on {args['env_id']}: actions of episode 0")
            if ep["frames"]:  # at the env's own speed (vehicle envs: 10 frames/s), at most 50 (viewers slow
                fps = min(50, int(env.metadata.get("render_fps") or 30))  # GIF delays under 20 ms down to 100)
                save_gif(ep["frames"], os.path.join(out_dir, "episode_0.gif"), fps=fps)
    env.close()
    _write_csv(os.path.join(out_dir, "returns.csv"), ["episode", "return"], [[k, r] for k, r in enumerate(returns)])
    mode = "deterministic" if deterministic else "stochastic"
    plot_episode_returns(returns, os.path.join(out_dir, "returns.png"),
                         f"{args['algorithm']} on {args['env_id']} ({mode})")
    return {"returns": returns, "mean_return": float(np.mean(returns)), "apprfunc": path, "out_dir": out_dir,
            "notes": notes}

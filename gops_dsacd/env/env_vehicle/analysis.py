"""The two vehicle-meeting analyses, on any policy (a trained network or a scripted controller).

A policy here is a callable obs -> action in [-1, 1]^2 on an env built by create_env (wrapped: actions scaled,
rewards unscaled when reward_scale = 1). example_run/analyze_static_obstacle.py and analyze_crossroad.py load a
trained run and call these functions.

Static obstacle: `static_obstacle_runs` rolls out N episodes from the symmetric start (obstacle exactly on the
centre line), each classified by `classify_pass`: "left" / "right" (the side of the obstacle the ego's centre was
on when it passed the obstacle's centre, without a collision or leaving the road) or "failure"; with drawn=True
from the env's drawn starts instead, where each pass is also compared with the shorter way round (`away_side`).
Crossroads: `crossroad_runs` rolls out N episodes per style from one start state (the other conditions fixed to
those a seed draws) and reports per style the steady-state tracking error (mean |lateral offset| to the lane centre
over the steps after `transient_s`, in cm, averaged over the runs without a collision, an off-road exit or a
stall), the collision rate, the mean return and the discounted start returns (Monte-Carlo, for comparison with a critic's
return distribution).
"""
from __future__ import annotations

import csv
import math
from typing import Any, Callable, Sequence

import numpy as np
import torch

from gops_dsacd.env.env_vehicle.meeting_common import OBS_NAMES
from gops_dsacd.env.env_vehicle.veh_meeting_crossroad import STYLE_COLOURS, STYLES

Policy = Callable[[np.ndarray], np.ndarray]
PASS_CLASSES = ("left", "right", "failure")
PASS_COLOURS = {"left": "#1f77b4", "right": "#2ca02c", "failure": "#d62728"}


# ---------------------------------------------------------------------- policies
def network_policy(networks: Any, deterministic: bool) -> Policy:
    """A trained container's act() as a numpy policy (no gradients)."""

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            a = networks.act(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0), deterministic=deterministic)
        return a[0].cpu().numpy()

    return act


def _unscale(obs: np.ndarray, env: Any) -> np.ndarray:
    return np.asarray(obs, dtype=np.float64) * env.unwrapped.obs_divisor


def _lane_keep(o: np.ndarray, env: Any, target_lat: float = 0.0, accel: float | None = None) -> np.ndarray:
    """PD steering onto a lateral offset target, P speed control onto v_ref; unit-scaled action."""
    base = env.unwrapped
    steer = 0.08 * (target_lat - o[1]) - 0.5 * o[2] - 0.1 * o[5]
    a = -1.0 * o[3] if accel is None else accel
    high = base.action_space.high.astype(np.float64)
    return np.clip(np.array([steer, a]) / high, -1.0, 1.0)


def scripted_swerve(env: Any, side: int, clearance: float = 2.9) -> Policy:
    """Static obstacle: steer to `clearance` m on `side` (+1 left, -1 right, 0 straight) while the obstacle is between
    9 m behind and 22 m ahead of the ego, back to the centre line otherwise."""

    def act(obs: np.ndarray) -> np.ndarray:
        o = _unscale(obs, env)
        near = -9.0 < o[6] < 22.0
        return _lane_keep(o, env, side * clearance if near else 0.0)

    return act


def scripted_yield(env: Any, gap: float = 1.5) -> Policy:
    """Crossroads: keep the lane at v_ref, brake fully while both vehicles' times to the conflict point (at their
    current speeds) are within `gap` seconds of each other and neither has passed it."""
    base = env.unwrapped

    def act(obs: np.ndarray) -> np.ndarray:
        o = _unscale(obs, env)
        u = base.v_ref + o[3]
        rel_x, rel_y, v_sur = o[6], o[7], o[9] + u
        accel = None
        if rel_x > -3.0 and rel_y < 3.0:
            t_ego = max(rel_x - 2.0, 0.0) / max(u, 0.1)
            t_sur = max(-rel_y, 0.0) / max(v_sur, 0.1)
            if abs(t_ego - t_sur) < gap:
                accel = -float(base.action_space.high[1])
        return _lane_keep(o, env, 0.0, accel)

    return act


# ---------------------------------------------------------------------- rollouts
def rollout(env: Any, policy: Policy, seed: int | None = None, options: dict[str, Any] | None = None,
            gamma: float = 1.0, tail_tolerance: float | None = None,
            first_action: np.ndarray | None = None) -> dict[str, Any]:
    """One episode: ego trajectory (x, y, u per step, start included), observations, actions, rewards, the last
    info, the discounted start return G0 and the per-step lateral offsets (after each step).

    first_action: the first step's action instead of the policy's (a return of Q(s0, a0) for a critic at a0).

    tail_tolerance: after a time-limit cut, the policy drives on until gamma^t < tail_tolerance (or a termination),
    and those rewards enter G0 only ("discounted_return"; "discounted_return_episode" is the episode's alone). A
    critic bootstraps at the cut, so the return it predicts is the uncut one. Everything else is the episode's."""
    obs, info = env.reset(seed=seed, options=options)
    base = env.unwrapped
    xs, ys, us = [base.ego[0]], [base.ego[1]], [base.ego[3]]
    others = [base.other_state()]
    observations, actions, rewards, offsets, collided, stalled = [obs], [], [], [], False, False
    done = False
    while not done:
        act = np.asarray(policy(obs) if first_action is None or actions else first_action, dtype=np.float64)
        obs, reward, terminated, truncated, info = env.step(act)
        done = terminated or truncated
        xs.append(base.ego[0])
        ys.append(base.ego[1])
        us.append(base.ego[3])
        others.append(base.other_state())
        observations.append(obs)
        actions.append(act)
        rewards.append(float(info.get("raw_reward", reward)))  # unscaled under create_env's RewardScaleWrapper
        offsets.append(float(info["lateral_offset"]))
        collided = collided or bool(info["collision"])
        stalled = stalled or bool(info.get("stalled", False))  # an env without the flag never stalls
    rew = np.asarray(rewards)
    g_episode = float(np.sum(rew * gamma ** np.arange(len(rew))))
    g0, discount, last_info = g_episode, gamma ** len(rew), info
    if tail_tolerance is not None and truncated and not terminated and gamma < 1.0:
        while discount >= tail_tolerance:  # TimeLimit keeps stepping the env after its cut
            obs, reward, terminated, _, tail_info = env.step(np.asarray(policy(obs), dtype=np.float64))
            g0 += discount * float(tail_info.get("raw_reward", reward))
            discount *= gamma
            if terminated:
                break
    return {"x": np.asarray(xs), "y": np.asarray(ys), "u": np.asarray(us), "others": np.asarray(others),
            "obs": np.asarray(observations), "act": np.asarray(actions), "rew": rew, "return": float(rew.sum()),
            "discounted_return": g0, "discounted_return_episode": g_episode,
            "lateral_offset": np.asarray(offsets), "info": last_info,
            "collision": collided, "off_road": bool(info["off_road"]), "stalled": stalled, "dt": base.dt}


def write_csv(path: str, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    return path


# episode seeds from here: above the reset seeds of training (run seed + k) and evaluation (run seed + 10 000 + k)
# for run seeds below 40 000; the samplers' later resets draw seeds at random, so an overlap is unlikely, not excluded
FRESH_SEED = 50_000


def transient_steps(transient_s: float, dt: float) -> int:
    """The steps a transient of transient_s seconds covers (a rollout's k-th offset is at (k + 1) dt): the window
    starts at the first step after it (1e-9: 0.3 s of 0.1 s steps is 3 steps, not 2). One rule for the check and
    the error."""
    return int(math.floor(transient_s / dt + 1e-9))


def check_transient(env: Any, transient_s: float) -> None:
    """A transient as long as the episodes leaves no step for the steady-state error: every run's would be NaN."""
    steps, wrapper = None, env
    while steps is None and wrapper is not None:  # the factory-built env has no spec: its TimeLimit says it
        steps = getattr(wrapper, "_max_episode_steps", None)
        wrapper = getattr(wrapper, "env", None)
    if steps is None:
        return
    duration = steps * float(env.unwrapped.dt)
    if not transient_s < duration or transient_steps(transient_s, float(env.unwrapped.dt)) >= steps:
        raise ValueError(f"--transient {transient_s:g}: the episodes last {duration:g} s ({steps} steps of "
                         f"{float(env.unwrapped.dt):g} s), so no step would be left for the steady-state error; "
                         f"allowed: seconds from 0 to below {duration:g}")


def steady_lateral_error(run: dict[str, Any], transient_s: float = 3.0) -> float:
    """Mean |lateral offset| (m) of one rollout after the first transient_s seconds; NaN for a run that collided,
    left the road, stalled (the env's `stalled` flag: an ego standing in the road drifts no further) or ended before
    then (its offsets say nothing about tracking: an off-road exit adds metres).
    On the crossroads the ego reaches the conflict point after about 4.5 s, so a 3 s transient keeps a yield inside
    the window: pass a longer transient_s for the error after the meeting."""
    skip = transient_steps(transient_s, run["dt"])
    if run["collision"] or run["off_road"] or run.get("stalled", False) or len(run["lateral_offset"]) <= skip:
        return math.nan
    return float(np.mean(np.abs(run["lateral_offset"][skip:])))


def _mean_cm(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return 100.0 * float(np.mean(finite)) if finite else math.nan


def fresh_episodes(env: Any, policy: Policy, n: int, seed: int = FRESH_SEED,
                   transient_s: float = 3.0) -> dict[str, Any]:
    """n episodes of either scenario from seeds seed, seed + 1, ... (randomised starts, drawn styles): return
    (mean, std), collision, off-road and stalled counts, and the steady-state lateral error (`steady_lateral_error`:
    per run in m, NaN where it collided, left the road or stalled; their mean over the others in cm). torch is seeded so that a
    stochastic network policy repeats."""
    torch.manual_seed(seed)
    runs = [rollout(env, policy, seed + k) for k in range(n)]
    returns = np.asarray([r["return"] for r in runs])
    lateral = [steady_lateral_error(r, transient_s) for r in runs]
    return {"runs": runs, "returns": returns, "mean_return": float(returns.mean()),
            "std_return": float(returns.std()), "collisions": sum(r["collision"] for r in runs),
            "off_road": sum(r["off_road"] for r in runs), "stalled": sum(r["stalled"] for r in runs),
            "steady_lateral_errors": lateral,
            "steady_lateral_error_cm": _mean_cm(lateral)}


# ---------------------------------------------------------------------- scenario 1: static obstacle
def classify_pass(run: dict[str, Any], obstacle: Sequence[float]) -> str:
    """"left" / "right": the ego passed the obstacle's centre (x) on that side without colliding or leaving the
    road; "failure" otherwise (collision, off road, or never got past it)."""
    if run["collision"] or run["off_road"]:
        return "failure"
    beyond = np.flatnonzero(run["x"] >= obstacle[0])
    if beyond.size == 0:
        return "failure"
    return "left" if run["y"][beyond[0]] > obstacle[1] else "right"  # a tie would be a collision, so never seen


def away_side(obstacle_offset: float) -> str:
    """The side of the shorter way round: away from the obstacle's offset to the reference line ("right" for an
    obstacle left of it). Not from the ego's start offset: the ego is back on the line well before the obstacle
    (a lane keeper within 3 cm 10 m before it). An offset of exactly 0 (the symmetric start) has none: "none"."""
    return "right" if obstacle_offset > 0 else "left" if obstacle_offset < 0 else "none"


def static_obstacle_runs(env: Any, policy: Policy, n: int, seed: int = 0, drawn: bool = False) -> dict[str, Any]:
    """n episodes from the symmetric start, or with drawn=True from the env's drawn starts (the obstacle's distance
    and offset, the ego's offsets; seeds seed, seed + 1, ...); torch is seeded so that a stochastic network policy
    repeats. Each run carries its obstacle; with drawn starts also its `away` side (`away_side`), and the result
    counts the passes on it (`away`): a policy whose side follows the drawn offset shows both families over the
    starts, whether or not it keeps both from one start."""
    torch.manual_seed(seed)
    runs = []
    for k in range(n):
        run = rollout(env, policy, seed + k, None if drawn else {"symmetric": True})
        base = env.unwrapped
        run["obstacle"] = tuple(base.obstacle)
        run["class"] = classify_pass(run, base.obstacle)
        if drawn:
            run["away"] = away_side(base.conditions["obstacle_offset"])
        runs.append(run)
    counts = {c: sum(r["class"] == c for r in runs) for c in PASS_CLASSES}
    out = {"runs": runs, "counts": counts, "obstacle": None if drawn else tuple(env.unwrapped.obstacle),
           "lane_width": env.unwrapped.lane_width, "mean_return": float(np.mean([r["return"] for r in runs])),
           "drawn": drawn}
    if drawn:
        out["away"] = sum(r["class"] == r["away"] for r in runs)
    return out


def _road_axes(ax: Any, lane_width: float, xlim: tuple[float, float]) -> None:
    from matplotlib.patches import Rectangle

    w = lane_width
    ax.add_patch(Rectangle((xlim[0], -w), xlim[1] - xlim[0], 2 * w, fc="#d9d9d9", ec="none", zorder=0))
    for c in (-w, w):
        ax.axhline(c, color="k", lw=1.0)
    ax.axhline(0.0, color="grey", lw=0.8, ls="--")


def plot_static_obstacle(result: dict[str, Any], png: str, title: str = "") -> str:
    """Every trajectory over the road, coloured by its class, the obstacle box in black."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    runs, drawn = result["runs"], result.get("drawn", False)
    # drawn starts: each run beside its own obstacle, x measured from that obstacle's centre (drawn at 25 to 35 m)
    shift = [r["obstacle"][0] if drawn else 0.0 for r in runs]
    boxes = [(0.0, *r["obstacle"][1:]) for r in runs] if drawn else [result["obstacle"]]
    xmin = min(float(r["x"].min()) - s for r, s in zip(runs, shift)) - 2.0
    xmax = max(max(float(r["x"].max()) - s for r, s in zip(runs, shift)), max(b[0] + b[2] for b in boxes) + 5.0)
    fig, ax = plt.subplots(figsize=(10, 3.2))
    _road_axes(ax, result["lane_width"], (xmin, xmax + 2.0))
    for cx, cy, hl, hw, _ in boxes:
        ax.add_patch(Rectangle((cx - hl, cy - hw), 2 * hl, 2 * hw, fc="k", alpha=0.08 if drawn else 1.0, zorder=3))
    seen = set()
    for r, s in zip(runs, shift):
        c = r["class"]
        ax.plot(r["x"] - s, r["y"], color=PASS_COLOURS[c], lw=0.9, alpha=0.7,
                label=None if c in seen else f"{c} ({result['counts'][c]})")
        seen.add(c)
    ax.set_xlim(xmin, xmax + 2.0)
    ax.set_ylim(-result["lane_width"] - 0.5, result["lane_width"] + 0.5)
    ax.set_xlabel("x from the obstacle's centre [m]" if drawn else "x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or f"{len(runs)} runs from {'drawn starts' if drawn else 'the symmetric start'}")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png


def plot_static_obstacle_families(rows: Sequence[dict[str, Any]], png: str, title: str = "") -> str:
    """Share of left passes, right passes and failures per saved network (rows: iteration and the three counts),
    as stacked bars: whether a run keeps both families, and for how long."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    its = [r["iteration"] for r in rows]
    pos = np.arange(len(rows))
    bottom = np.zeros(len(rows))
    fig, ax = plt.subplots(figsize=(max(4.0, 0.5 * len(rows) + 2.0), 3.2))
    for c in PASS_CLASSES:
        share = np.array([r[c] / max(1, sum(r[k] for k in PASS_CLASSES)) for r in rows])
        ax.bar(pos, share, bottom=bottom, color=PASS_COLOURS[c], label=c, width=0.8)
        bottom += share
    ax.set_xticks(pos, [str(i) for i in its], rotation=60, fontsize=7)
    ax.set_xlabel("saved network (iteration)")
    ax.set_ylabel("share of runs")
    ax.set_ylim(0.0, 1.0)
    ax.set_title(title or "runs from the symmetric start, per saved network", fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png


def write_static_obstacle_csv(result: dict[str, Any], path: str) -> str:
    """One row per run; with drawn starts also the obstacle's distance and offset and the away side."""
    drawn = result.get("drawn", False)
    rows = [(k, r["class"], round(r["return"], 4), len(r["rew"]), round(float(np.max(r["y"])), 4),
             round(float(np.min(r["y"])), 4))
            + ((round(r["obstacle"][0], 4), round(r["obstacle"][1], 4), r["away"]) if drawn else ())
            for k, r in enumerate(result["runs"])]
    return write_csv(path, ["run", "class", "return", "steps", "max_y", "min_y"]
                     + (["obstacle_x", "obstacle_y", "away_side"] if drawn else []), rows)


# ---------------------------------------------------------------------- scenario 2: crossroads
def crossroad_runs(env: Any, policy: Policy, n_per_style: int, seed: int = 0, transient_s: float = 3.0,
                   gamma: float = 0.99, styles: Sequence[str] = STYLES,
                   first_action: np.ndarray | None = None) -> dict[str, Any]:
    """n_per_style episodes per style from the start state that `seed` draws (its other conditions fixed), each
    with its own seed for the surrounding vehicle's noise (and torch seeded for a stochastic policy). The start
    returns (`discounted_returns`, beside the critic's) run on past the time limit to gamma^t < 1e-3; the
    episodes' own are `discounted_returns_episode`. With `first_action`, every run takes it as its first action
    (the returns of Q(s0, a0) at that action; a diffusion chain draws another first action per run otherwise)."""
    torch.manual_seed(seed)
    _, info = env.reset(seed=seed)
    start = {k: v for k, v in info["conditions"].items() if k != "style"}
    per_style: dict[str, Any] = {}
    for j, style in enumerate(styles):
        runs = [rollout(env, policy, seed + 1 + j * n_per_style + k, {**start, "style": style}, gamma, 1e-3,
                        first_action) for k in range(n_per_style)]
        per_style[style] = {
            "runs": runs,
            "steady_lateral_error_cm": _mean_cm([steady_lateral_error(r, transient_s) for r in runs]),
            "collision_rate": float(np.mean([r["collision"] for r in runs])),
            "off_road_rate": float(np.mean([r["off_road"] for r in runs])),
            "stall_rate": float(np.mean([r["stalled"] for r in runs])),
            "mean_return": float(np.mean([r["return"] for r in runs])),
            "discounted_returns": np.array([r["discounted_return"] for r in runs]),
            "discounted_returns_episode": np.array([r["discounted_return_episode"] for r in runs]),
        }
    return {"start": start, "seed": seed, "gamma": gamma, "transient_s": transient_s, "styles": per_style,
            "start_obs": runs[0]["obs"][0], "start_act": runs[0]["act"][0],  # the last style's first run
            "lane_width": env.unwrapped.lane_width, "conflict": tuple(env.unwrapped.conflict)}


def write_crossroad_csv(result: dict[str, Any], path: str) -> str:
    rows = [(s, len(v["runs"]), round(v["steady_lateral_error_cm"], 3), round(v["collision_rate"], 4),
             round(v["off_road_rate"], 4), round(v["stall_rate"], 4), round(v["mean_return"], 4), round(float(v["discounted_returns"].mean()), 4),
             round(float(v["discounted_returns_episode"].mean()), 4))
            for s, v in result["styles"].items()]
    return write_csv(path, ["style", "runs", "steady_lateral_error_cm", "collision_rate", "off_road_rate",
                            "stall_rate", "mean_return", "mean_discounted_return", "mean_discounted_return_episode"], rows)


def plot_crossroad(result: dict[str, Any], trajectories_png: str, speeds_png: str, title: str = "") -> tuple[str, str]:
    """Per style (one column each): both vehicles' paths over the crossing (trajectories_png); the ego's speed
    with the other's, and below it the ego's lateral offset from its lane centre over time (speeds_png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = list(result["styles"])
    w = result["lane_width"]
    fig, axes = plt.subplots(1, len(styles), figsize=(4.2 * len(styles), 4.2), squeeze=False)
    for ax, style in zip(axes[0], styles):
        v = result["styles"][style]
        ax.add_patch(plt.Rectangle((-45, -w), 90, 2 * w, fc="#d9d9d9", ec="none", zorder=0))
        ax.add_patch(plt.Rectangle((-w, -45), 2 * w, 90, fc="#d9d9d9", ec="none", zorder=0))
        for r in v["runs"]:
            ax.plot(r["x"], r["y"], color="#1f77b4", lw=0.8, alpha=0.6)
            ax.plot(r["others"][:, 0], r["others"][:, 1], color=STYLE_COLOURS[style], lw=0.8, alpha=0.6)
            if r["collision"]:
                ax.plot(r["x"][-1], r["y"][-1], "kx", ms=6)
        ax.plot(*result["conflict"], marker="+", color="k", ms=10)
        ax.set_xlim(-45, 45)
        ax.set_ylim(-45, 45)
        ax.set_aspect("equal")
        lateral = v["steady_lateral_error_cm"]  # NaN: no run of the style qualified
        ax.set_title(f"{style}: lat. err {f'{lateral:.1f} cm' if math.isfinite(lateral) else 'none'}, collisions "
                     f"{100 * v['collision_rate']:.0f} %, off road {100 * v['off_road_rate']:.0f} %"
                     + (f", stalled {100 * v['stall_rate']:.0f} %" if v.get("stall_rate") else ""), fontsize=9)
        ax.set_xlabel("x [m]")
    axes[0][0].set_ylabel("y [m]")
    fig.suptitle(title or "ego (blue) and surrounding vehicle per style")
    fig.tight_layout()
    fig.savefig(trajectories_png, dpi=110)
    plt.close(fig)

    # second row: the ego's lateral offset over time, the quantity of the steady-state error (invisible at the
    # scale of the paths above)
    fig, axes = plt.subplots(2, len(styles), figsize=(4.2 * len(styles), 6.4), squeeze=False, sharey="row",
                             sharex=True)
    for col, style in enumerate(styles):
        ax, lat = axes[0][col], axes[1][col]
        for r in result["styles"][style]["runs"]:
            t = np.arange(len(r["u"])) * r["dt"]
            ax.plot(t, r["u"], color="#1f77b4", lw=0.8, alpha=0.6)
            ax.plot(t, r["others"][:, 3], color=STYLE_COLOURS[style], lw=0.8, alpha=0.6)
            lat.plot(t[1:], 100.0 * r["lateral_offset"], color="#1f77b4", lw=0.8, alpha=0.6)
        ax.set_title(f"{style}: ego (blue), the other vehicle (colour)", fontsize=9)
        lat.axvline(result["transient_s"], color="k", lw=0.8, ls="--")
        lat.axhline(0.0, color="k", lw=0.5)
        lat.set_xlabel("t [s]")
        for a in (ax, lat):
            a.grid(alpha=0.3)
    axes[0][0].set_ylabel("speed [m/s]")
    axes[1][0].set_ylabel("ego lateral offset [cm]\n(dashed: end of the transient)")
    fig.tight_layout()
    fig.savefig(speeds_png, dpi=110)
    plt.close(fig)
    return trajectories_png, speeds_png


def critic_return_distribution(networks: Any, value_func_name: str, obs: np.ndarray, act: np.ndarray,
                               reward_scale: float, n: int = 2000, seed: int = 0) -> dict[str, Any]:
    """The return law at (obs, act) of the twin critic the targets take (the lower mean, as
    return_distribution.critic_return_samples), in unscaled reward units: samples of a DiffusionValueNet ({"kind":
    "samples", "samples": [n], "estimate": the lower of the twins' default mean estimates, the Q the actor
    follows}), drawn from `seed` on a forked RNG, or the (mean, std) of a Gaussian ActionValueDistri ({"kind":
    "gaussian"}); any other critic gives {"kind": "point", "value"} (a scalar Q)."""
    from gops_dsacd.utils.return_distribution import critic_return_samples, pick_twin

    o = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
    a = torch.as_tensor(act, dtype=torch.float32).unsqueeze(0)
    with torch.no_grad(), torch.random.fork_rng(devices=[]):  # a sampled mean estimate draws from the global RNG
        torch.manual_seed(seed)
        if value_func_name == "DiffusionValueNet":
            z, _ = critic_return_samples(networks, obs, act, n, reward_scale, seed)
            twins = [networks.q1] + ([networks.q2] if hasattr(networks, "q2") else [])
            estimate = min(float(q(o, a).reshape(-1)[0]) for q in twins) / reward_scale
            return {"kind": "samples", "samples": z, "mean": float(z.mean()), "estimate": estimate}
        out = pick_twin(networks, o, a)(o, a)
    if out.shape[-1] == 2 and out.dim() == 2:
        mean, std = (float(v) / reward_scale for v in out[0])
        return {"kind": "gaussian", "mean": mean, "std": std}
    value = float(out.reshape(-1)[0]) / reward_scale
    return {"kind": "point", "value": value, "mean": value}


def plot_return_distribution(critic: dict[str, Any], result: dict[str, Any], png: str,
                             style_probs: Sequence[float] | None = None, title: str = "") -> str:
    """The critic's return law at the start next to the Monte-Carlo discounted returns of each style (their
    histograms scaled by the style probabilities, so together they are the start state's mixture)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = list(result["styles"])
    probs = np.full(len(styles), 1.0 / len(styles)) if style_probs is None else np.asarray(style_probs, float)
    mc = [result["styles"][s]["discounted_returns"] for s in styles]
    values = np.concatenate(mc + ([critic["samples"]] if critic["kind"] == "samples" else []))
    lo, hi = float(values.min()), float(values.max())
    if critic["kind"] == "gaussian":
        lo, hi = min(lo, critic["mean"] - 4 * critic["std"]), max(hi, critic["mean"] + 4 * critic["std"])
    pad = 0.05 * max(hi - lo, 1.0)
    bins = np.linspace(lo - pad, hi + pad, 60)
    width = bins[1] - bins[0]
    fig, ax = plt.subplots(figsize=(7, 4))
    bottom = np.zeros(len(bins) - 1)
    for s, g, p in zip(styles, mc, probs):
        h, _ = np.histogram(g, bins=bins)
        density = p * h / max(len(g), 1) / width
        ax.bar(bins[:-1], density, width=width, bottom=bottom, align="edge", color=STYLE_COLOURS[s], alpha=0.6,
               label=f"Monte-Carlo, {s} (x{p:.2f})")
        bottom += density
    if critic["kind"] == "samples":
        ax.hist(critic["samples"], bins=bins, density=True, histtype="step", color="k", lw=1.5,
                label=f"DVN samples at the start (n={len(critic['samples'])})")
    elif critic["kind"] == "gaussian":
        grid = np.linspace(bins[0], bins[-1], 400)
        pdf = np.exp(-0.5 * ((grid - critic["mean"]) / max(critic["std"], 1e-9)) ** 2) / (
            max(critic["std"], 1e-9) * math.sqrt(2 * math.pi))
        ax.plot(grid, pdf, color="k", lw=1.5, label=f"Gaussian critic N({critic['mean']:.1f}, {critic['std']:.1f}^2)")
    else:
        ax.axvline(critic["value"], color="k", lw=1.5, label=f"critic Q = {critic['value']:.1f}")
    ax.set_xlabel(f"discounted return from the start (gamma = {result['gamma']})")
    ax.set_ylabel("density")
    ax.set_title(title or "return distribution at the start")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png


__all__ = ["OBS_NAMES", "PASS_CLASSES", "Policy", "away_side", "classify_pass", "critic_return_distribution", "crossroad_runs",
           "network_policy", "plot_crossroad", "plot_return_distribution", "plot_static_obstacle", "rollout",
           "scripted_swerve", "scripted_yield", "static_obstacle_runs", "write_crossroad_csv", "write_csv",
           "write_static_obstacle_csv"]

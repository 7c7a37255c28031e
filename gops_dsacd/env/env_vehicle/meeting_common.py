"""What the two vehicle-meeting envs share: a straight reference path, tracking errors in the ego frame, the reward
terms, the observation layout, action checks, and a matplotlib top-down view (render_mode="rgb_array").

The ego is the GOPS 3-DOF bicycle (`vehicle_dynamics.step_numpy`), state [x, y, phi, u, v, omega], action
[front steer delta (rad), longitudinal acceleration a_x (m/s^2)] bounded by +/- steer_max and +/- accel_max.
Its reference is a point moving along a straight path at v_ref from the ego's start; the tracking errors are the
ego's position minus that point, rotated into the ego frame (GOPS's convention): e_lon (ahead +), e_lat (left +);
e_phi is the heading minus the path heading (wrapped), e_speed = u - v_ref.

Observation (float, every entry divided by its scale (the scenario's OBS_SCALES, or `obs_scales` by name) and
clipped to +/- OBS_CLIP), one "other" object (the static
obstacle or the surrounding vehicle), see OBS_NAMES:
  0 e_lon, 1 e_lat, 2 e_phi, 3 e_speed, 4 v (ego lateral speed), 5 omega (ego yaw rate),
  6 rel_x, 7 rel_y (the other's centre minus the ego's, in the ego frame), 8 rel_heading (its heading minus the
  ego's, wrapped), 9 rel_speed (its speed minus the ego's u).
Reward: -(sum of the weighted squared terms below) - penalty, where every error is clipped to +/- its clip first, so
one step costs at most sum(w * clip^2) + the action terms at the bounds (2.2325 with the defaults and the box of
scenario 1). A collision or leaving the road costs the penalty (100) once and ends the episode: more than any one
step, though not more than a whole episode at the worst tracking (100 steps of 2.2325); with lateral weight 1.0
(the crossroads scripts) a step costs up to 10.33:
  lateral w 0.1 (e_lat, clip 3 m), longitudinal 0.01 (e_lon, clip 5 m), heading 0.1 (e_phi, clip 1 rad),
  speed 0.04 (e_speed, clip 4 m/s), yaw_rate 0.1 (omega, clip 1 rad/s), steer 1.0 (delta, rad), accel 0.02 (a_x),
  and lateral_abs 0 (|e_lat|, not squared, the lateral clip; off by default: it adds lateral_abs * 3 to the bound).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import gymnasium as gym
import numpy as np

from gops_dsacd.env.env_vehicle.geometry import DEFAULT_LENGTH, DEFAULT_WIDTH, heading_error, wrap_angle
from gops_dsacd.env.env_vehicle.vehicle_dynamics import VehicleParams, step_numpy

OBS_NAMES = ("e_lon", "e_lat", "e_phi", "e_speed", "v", "omega", "rel_x", "rel_y", "rel_heading", "rel_speed")
OBS_CLIP = 5.0  # normalised units; far objects saturate instead of growing without bound

REWARD_WEIGHTS: dict[str, float] = {"lateral": 0.1, "longitudinal": 0.01, "heading": 0.1, "speed": 0.04,
                                    "yaw_rate": 0.1, "steer": 1.0, "accel": 0.02, "lateral_abs": 0.0}
ERROR_CLIPS: dict[str, float] = {"lateral": 3.0, "longitudinal": 5.0, "heading": 1.0, "speed": 4.0, "yaw_rate": 1.0}
REWARD_TERMS = tuple(REWARD_WEIGHTS)


def check_keys(what: str, given: Iterable[str], allowed: Iterable[str]) -> None:
    """ValueError naming the first key of `given` that is not in `allowed`, and the allowed keys."""
    allowed = list(allowed)
    for key in given:
        if key not in allowed:
            raise ValueError(f"unknown {what} key {key!r}; allowed: {', '.join(allowed)}")


def number(what: str, value: Any) -> float:
    """float(value), or a ValueError naming `what` (float() alone names neither the key nor what is allowed)."""
    if isinstance(value, bool):
        raise ValueError(f"{what}={value!r}; allowed: a number")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}={value!r}; allowed: a number") from None


def bounded(what: str, value: Any, positive: bool = False, unit: str = "") -> float:
    """number(what, value), refused unless finite and >= 0 (> 0 where positive)."""
    v = number(what, value)
    if not (math.isfinite(v) and (v > 0 if positive else v >= 0)):
        raise ValueError(f"{what}={value!r}; allowed: a finite number {'>' if positive else '>='} 0{unit}")
    return v


def merged(what: str, defaults: Mapping[str, float], given: Mapping[str, float] | None,
           positive: bool = False) -> dict[str, float]:
    """defaults updated by `given`, unknown keys and negative or non-finite values refused (and 0 where positive)."""
    given = dict(given or {})
    check_keys(what, given, defaults)
    return {k: bounded(f"{what}[{k!r}]", v, positive) for k, v in {**defaults, **given}.items()}


def episode_steps(max_episode_steps: int | None, default: int) -> int:
    """The TimeLimit length: `default` for None, else a positive integer (0 or a fraction raise)."""
    if max_episode_steps is None:
        return default
    if isinstance(max_episode_steps, bool) or int(max_episode_steps) != max_episode_steps or max_episode_steps < 1:
        raise ValueError(f"max_episode_steps={max_episode_steps!r}; allowed: an integer >= 1 (or None: {default})")
    return int(max_episode_steps)


def check_range(name: str, value: Sequence[float]) -> tuple[float, float]:
    """(low, high) with low <= high, both finite: the interval a reset draws a condition from."""
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r}; allowed: a pair (low, high) of numbers") from None
    if not (math.isfinite(low) and math.isfinite(high) and low <= high):
        raise ValueError(f"{name}={value!r}; allowed: finite numbers with low <= high")
    return low, high


@dataclass(frozen=True)
class StraightPath:
    """The reference line through (x0, y0) with direction `heading`; s is the arc length from (x0, y0)."""

    x0: float
    y0: float
    heading: float

    def point(self, s: float) -> np.ndarray:
        return np.array([self.x0 + s * math.cos(self.heading), self.y0 + s * math.sin(self.heading)])

    def arc_length(self, xy: np.ndarray) -> float:
        return float((xy[0] - self.x0) * math.cos(self.heading) + (xy[1] - self.y0) * math.sin(self.heading))

    def offset(self, xy: np.ndarray) -> float:
        """Signed distance to the line, left +: the path-frame lateral error (what the analysis reports in cm)."""
        return float(-(xy[0] - self.x0) * math.sin(self.heading) + (xy[1] - self.y0) * math.cos(self.heading))


def to_ego_frame(dx: float, dy: float, phi: float) -> tuple[float, float]:
    """A world-frame vector rotated into the frame of a vehicle with heading phi: (ahead, left)."""
    c, s = math.cos(phi), math.sin(phi)
    return c * dx + s * dy, -s * dx + c * dy


def tracking_errors(ego: np.ndarray, path: StraightPath, s_ref: float, v_ref: float) -> dict[str, float]:
    """e_lon, e_lat (ego minus the reference point at s_ref, ego frame), e_phi, e_speed."""
    ref = path.point(s_ref)
    e_lon, e_lat = to_ego_frame(ego[0] - ref[0], ego[1] - ref[1], ego[2])
    return {"e_lon": float(e_lon), "e_lat": float(e_lat), "e_phi": float(heading_error(ego[2], path.heading)),
            "e_speed": float(ego[3] - v_ref)}


def reward_terms(errors: Mapping[str, float], omega: float, action: np.ndarray, weights: Mapping[str, float],
                 clips: Mapping[str, float]) -> dict[str, float]:
    """The weighted squared penalties (each >= 0; the reward is minus their sum, minus any penalty)."""
    values = {"lateral": errors["e_lat"], "longitudinal": errors["e_lon"], "heading": errors["e_phi"],
              "speed": errors["e_speed"], "yaw_rate": omega}
    terms = {k: weights[k] * min(abs(v), clips[k]) ** 2 for k, v in values.items()}
    terms["steer"] = weights["steer"] * float(action[0]) ** 2
    terms["accel"] = weights["accel"] * float(action[1]) ** 2
    # |e_lat| (not squared): a squared penalty's slope vanishes at the lane centre, so a 5 cm offset costs almost
    # nothing to keep; this one's slope does not (off by default: weight 0)
    terms["lateral_abs"] = weights["lateral_abs"] * min(abs(errors["e_lat"]), clips["lateral"])
    return terms


def vehicle_corners(x: float, y: float, phi: float, length: float, width: float) -> np.ndarray:
    """The 4 corners [4, 2] of a length x width box centred at (x, y) turned by phi (for drawing)."""
    c, s = math.cos(phi), math.sin(phi)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * np.array([length / 2, width / 2])
    return np.column_stack([x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]])


class TopDownRenderer:
    """A reusable Agg figure of size (width, height) pixels. Pickles (and deep-copies) to its size only: env state
    snapshots never carry a figure, and a restored env draws into a fresh one."""

    def __init__(self, size: tuple[int, int] = (480, 240)):
        self.size = (int(size[0]), int(size[1]))
        self._fig = self._ax = None

    def __getstate__(self) -> dict[str, Any]:
        return {"size": self.size}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["size"])

    def draw(self, scene: Any) -> np.ndarray:
        """scene.draw_scene(ax) draws in metres; returns the frame as [height, width, 3] uint8."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if self._fig is None:
            dpi = 100
            self._fig = Figure(figsize=(self.size[0] / dpi, self.size[1] / dpi), dpi=dpi)
            FigureCanvasAgg(self._fig)
            self._ax = self._fig.add_axes((0, 0, 1, 1))
        ax = self._ax
        ax.clear()
        ax.set_axis_off()
        ax.set_facecolor("#3f7f3f")
        self._fig.set_facecolor("#4f8f4f")  # grass
        scene.draw_scene(ax)
        ax.set_aspect("equal", adjustable="datalim")
        self._fig.canvas.draw()
        frame = np.asarray(self._fig.canvas.buffer_rgba())[..., :3]
        return np.ascontiguousarray(frame, dtype=np.uint8)

    def close(self) -> None:
        self._fig = self._ax = None


class VehMeetingEnv(gym.Env):
    """The ego, its reference path, one other object, the reward and the renderer; a scenario subclass supplies:
    `_draw_conditions(options)` (the reset draws, as a dict), `_setup(conditions)` (sets self.path, self.ego and its
    objects), `_move_others()`, `other_state() -> (x, y, phi, speed)`, `_collides() -> bool`, `_off_road() -> bool`,
    `_scenario_info() -> dict`, `_view() -> (xmin, xmax, ymin, ymax)` and `_draw_background(ax)`."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    OBS_SCALES = np.ones(len(OBS_NAMES))  # set by each scenario (documented there)
    FLAG_OPTIONS: tuple[str, ...] = ()  # reset options that are not drawn conditions (e.g. "symmetric")
    observation_names = OBS_NAMES  # read by the policy runner to name its CSV columns and plot legends

    def __init__(self, *, v_ref: float, dt: float, steer_max: float, accel_max: float,
                 reward_weights: Mapping[str, float] | None, error_clips: Mapping[str, float] | None,
                 collision_penalty: float, offroad_penalty: float | None, collision_margin: float,
                 vehicle_length: float, vehicle_width: float, render_mode: str | None, render_size: tuple[int, int],
                 obs_scales: Mapping[str, float] | None = None, stall_speed: float = 1.0, stall_time: float = 0.5):
        self.v_ref, self.dt, steer_max, accel_max, self.vehicle_length, self.vehicle_width = (
            bounded(name, value, positive=True) for name, value in (
                ("v_ref", v_ref), ("dt", dt), ("steer_max", steer_max), ("accel_max", accel_max),
                ("vehicle_length", vehicle_length), ("vehicle_width", vehicle_width)))
        # a negative penalty would reward a crash; a negative margin below -(r_a + r_b) flips the squared test
        self.collision_penalty = bounded("collision_penalty", collision_penalty)
        self.collision_margin = bounded("collision_margin", collision_margin)
        self.offroad_penalty = (self.collision_penalty if offroad_penalty is None
                                else bounded("offroad_penalty", offroad_penalty))
        self.stall_speed = bounded("stall_speed", stall_speed, unit=" (m/s)")
        self.stall_time = bounded("stall_time", stall_time, positive=True, unit=" (s)")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}; allowed: None, 'rgb_array'")
        self.params = VehicleParams(dt=self.dt)
        self.weights = merged("reward_weights", REWARD_WEIGHTS, reward_weights)
        self.clips = merged("error_clips", ERROR_CLIPS, error_clips)
        # the observation divides by them: > 0
        self.obs_scales = merged("obs_scales", dict(zip(OBS_NAMES, map(float, self.OBS_SCALES))), obs_scales,
                                 positive=True)
        self.obs_divisor = np.array([self.obs_scales[k] for k in OBS_NAMES])
        self.slow_steps = 0  # steps in a row with the ego's u below stall_speed
        self.action_high = np.array([steer_max, accel_max], dtype=np.float64)  # the bounds checked in step
        self.action_space = gym.spaces.Box(-self.action_high.astype(np.float32), self.action_high.astype(np.float32),
                                           dtype=np.float32)
        self.observation_space = gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (len(OBS_NAMES),), np.float32)
        self.render_mode = render_mode
        self.renderer = TopDownRenderer(render_size)
        self.ego = np.zeros(6)
        self.path = StraightPath(0.0, 0.0, 0.0)
        self.s_ref = 0.0
        self.steps = 0
        self.trail: list[tuple[float, float]] = []
        self.conditions: dict[str, Any] = {}
        self._was_reset = False

    # ------------------------------------------------------------------ gymnasium API
    def resolved_kwargs(self) -> dict[str, Any]:
        """The constructor arguments whose None default this env resolves, as it resolved them (the tables of this
        module merged with what was given): config.json records them (`create_env.env_resolved_kwargs`), so that a
        later change of REWARD_WEIGHTS or ERROR_CLIPS cannot alter a rebuild or a resume unseen. offroad_penalty
        None is a rule, not a table (the collision penalty): it stays None, so that an evaluation with another
        collision_penalty moves it too."""
        return {"reward_weights": dict(self.weights), "error_clips": dict(self.clips),
                "obs_scales": dict(self.obs_scales)}

    def after_state_restore(self) -> None:
        """Called by env_state.set_env_state: a checkpoint saved before a reward or clip entry existed (lateral_abs,
        2026-12-25) restores a table without it, and the resumed run stopped with a KeyError at its first step. A
        new entry's default is the old behaviour (lateral_abs 0: no such term), so the tables' defaults fill the gap."""
        self.weights = {**REWARD_WEIGHTS, **self.weights}
        self.clips = {**ERROR_CLIPS, **self.clips}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.conditions = self._draw_conditions(dict(options or {}))
        self._setup(self.conditions)
        if self._off_road() or self._collides():  # reset options (or draw ranges) that end the episode at once
            self._was_reset = False
            where = "off the road" if self._off_road() else "in a collision"
            raise ValueError(f"reset conditions {self.conditions} start the ego {where}; allowed: a start on the "
                             f"road and clear of the others (check the reset options and the *_range arguments)")
        self.s_ref = self.path.arc_length(self.ego[:2])  # the reference point starts beside the ego
        self.steps = 0
        self.slow_steps = 0
        self.trail = [(float(self.ego[0]), float(self.ego[1]))]
        self._was_reset = True
        info = {"conditions": dict(self.conditions), **self._scenario_info()}
        return self._obs(), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._require_reset("step")
        act, clipped = self._check_action(action)
        self._move_others()  # the others decide from the state before this step, as the ego does
        self.ego = step_numpy(self.ego, act, self.params)
        self.s_ref += self.v_ref * self.dt
        self.steps += 1
        self.slow_steps = self.slow_steps + 1 if self.ego[3] < self.stall_speed else 0
        self.trail.append((float(self.ego[0]), float(self.ego[1])))
        errors = tracking_errors(self.ego, self.path, self.s_ref, self.v_ref)
        terms = reward_terms(errors, float(self.ego[5]), act, self.weights, self.clips)
        collision, off_road = bool(self._collides()), bool(self._off_road())
        penalty = self.collision_penalty if collision else (self.offroad_penalty if off_road else 0.0)
        reward = -sum(terms.values()) - penalty
        info = {**{f"cost_{k}": v for k, v in terms.items()}, "penalty": penalty, "collision": collision,
                "off_road": off_road, "stalled": self._stalled(), "action_clipped": clipped, **errors,
                "lateral_offset": self.path.offset(self.ego[:2]), "time": self.steps * self.dt,
                **self._scenario_info()}
        return self._obs(), float(reward), collision or off_road, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        self._require_reset("render")
        return self.renderer.draw(self)

    def close(self) -> None:
        self.renderer.close()

    # ------------------------------------------------------------------ shared pieces
    def _stalled(self) -> bool:
        """The ego's speed was below stall_speed at the end of each of the last stall_time / dt steps (5 at the
        defaults; so from 0.4 to 0.5 s after it first fell below). Not an end and not a cost: a flag
        for evaluations (eval_failure_keys) and the analyses, since no scenario needs a stop and the error clips
        bound what a standing ego pays, so a policy may learn to stop in the road and still return well."""
        return self.slow_steps * self.dt >= self.stall_time - 1e-9

    def _require_reset(self, what: str) -> None:
        if not self._was_reset:  # gym.make's order check says so too; a directly built env would step a zero state
            raise RuntimeError(f"{type(self).__name__}.{what}() before reset(): call reset() first")

    def _check_action(self, action: Any) -> tuple[np.ndarray, int]:
        """(the action clipped to the box, float64; how many entries were outside it). NaN/inf raise."""
        if action is None:  # np.asarray(None, float) is nan: "action nan has shape ()"
            raise ValueError("action None; allowed: shape (2,), [steer (rad), acceleration (m/s^2)]")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action {a.tolist()!r} has shape {a.shape}; allowed: shape (2,), "
                             f"[steer (rad), acceleration (m/s^2)]")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action {a.tolist()} has a NaN or infinite entry ([steer, acceleration])")
        high = self.action_high  # float64: an action exactly at steer_max is not counted as clipped, nor one at
        # the float32 box bound (0.3 rounds up to 0.30000001): the scaling wrapper sends that for a unit action of 1
        limit = np.maximum(high, self.action_space.high.astype(np.float64))
        clipped = int(np.sum((a < -limit) | (a > limit)))
        return np.clip(a, -high, high), clipped

    def _obs(self) -> np.ndarray:
        x, y, phi, u, v, omega = self.ego
        errors = tracking_errors(self.ego, self.path, self.s_ref, self.v_ref)
        ox, oy, ophi, ospeed = self.other_state()
        rel_x, rel_y = to_ego_frame(ox - x, oy - y, phi)
        raw = np.array([errors["e_lon"], errors["e_lat"], errors["e_phi"], errors["e_speed"], v, omega,
                        rel_x, rel_y, float(wrap_angle(ophi - phi)), ospeed - u])
        return np.clip(raw / self.obs_divisor, -OBS_CLIP, OBS_CLIP).astype(np.float32)

    def _draw_conditions(self, options: dict[str, Any]) -> dict[str, Any]:
        raise NotImplementedError

    def _setup(self, conditions: dict[str, Any]) -> None:
        raise NotImplementedError

    def _move_others(self) -> None:
        raise NotImplementedError

    def other_state(self) -> tuple[float, float, float, float]:
        raise NotImplementedError

    def _collides(self) -> bool:
        raise NotImplementedError

    def _off_road(self) -> bool:
        raise NotImplementedError

    def _scenario_info(self) -> dict[str, Any]:
        return {}

    def draw_conditions_from(self, options: dict[str, Any], draws: dict[str, tuple[float, float]],
                             fixed: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Uniform draws for every key of `draws` (always all of them, in order, so that an option fixing one
        condition leaves the others as the same seed would draw them), then `fixed` (e.g. a symmetric start),
        then the options' values (finite numbers; unknown keys raise). The scenario checks the result."""
        out: dict[str, Any] = {k: float(self.np_random.uniform(lo, hi)) for k, (lo, hi) in draws.items()}
        out.update(fixed or {})
        check_keys("reset option", options, list(out) + list(self.FLAG_OPTIONS))
        for key, value in options.items():
            try:
                out[key] = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"reset option {key}={value!r}; allowed: a number") from None
            if not math.isfinite(out[key]):
                raise ValueError(f"reset option {key}={value!r}; allowed: a finite number")
        return out

    # ------------------------------------------------------------------ drawing
    def draw_scene(self, ax: Any) -> None:
        from matplotlib.patches import Polygon

        xmin, xmax, ymin, ymax = self._view()
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
        self._draw_background(ax)
        trail = np.asarray(self.trail)
        ax.plot(trail[:, 0], trail[:, 1], color="#8fd0ff", lw=1.2, zorder=3)
        ax.add_patch(Polygon(vehicle_corners(*self.ego[:3], self.vehicle_length, self.vehicle_width),
                             closed=True, fc="#1f77b4", ec="white", lw=1.0, zorder=5))
        ax.text(xmin + 0.02 * (xmax - xmin), ymax - 0.04 * (ymax - ymin),
                f"t = {self.steps * self.dt:4.1f} s   u = {self.ego[3]:4.1f} m/s", color="white", fontsize=8,
                va="top", zorder=6)

    def _view(self) -> tuple[float, float, float, float]:
        raise NotImplementedError

    def _draw_background(self, ax: Any) -> None:
        raise NotImplementedError


def draw_straight_road(ax: Any, axis: str, centre: float, half_width: float, lo: float, hi: float,
                       lane_lines: Sequence[float] = (), dashed: Sequence[float] = ()) -> None:
    """A grey road along x (axis="x": y in centre +/- half_width) or y, from lo to hi, with solid edge lines at
    `lane_lines` and dashed ones at `dashed` (coordinates across the road)."""
    from matplotlib.patches import Rectangle

    if axis == "x":
        ax.add_patch(Rectangle((lo, centre - half_width), hi - lo, 2 * half_width, fc="#505050", ec="none", zorder=1))
        for c in lane_lines:
            ax.plot([lo, hi], [c, c], color="white", lw=1.2, zorder=2)
        for c in dashed:
            ax.plot([lo, hi], [c, c], color="white", lw=1.0, ls=(0, (4, 4)), zorder=2)
    else:
        ax.add_patch(Rectangle((centre - half_width, lo), 2 * half_width, hi - lo, fc="#505050", ec="none", zorder=1))
        for c in lane_lines:
            ax.plot([c, c], [lo, hi], color="white", lw=1.2, zorder=2)
        for c in dashed:
            ax.plot([c, c], [lo, hi], color="white", lw=1.0, ls=(0, (4, 4)), zorder=2)


__all__ = ["DEFAULT_LENGTH", "DEFAULT_WIDTH", "ERROR_CLIPS", "OBS_CLIP", "OBS_NAMES", "REWARD_TERMS",
           "REWARD_WEIGHTS", "StraightPath", "TopDownRenderer", "VehMeetingEnv", "check_keys", "check_range",
           "draw_straight_road", "episode_steps", "merged", "reward_terms", "to_ego_frame", "tracking_errors",
           "vehicle_corners"]

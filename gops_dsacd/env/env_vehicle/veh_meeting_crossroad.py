"""Scenario 2 of the paper: meeting a surrounding vehicle at a crossroads (env_id veh_meeting_crossroad, gymnasium
id gops_dsacd/VehMeetingCrossroad-v0).

Two straight two-lane roads (lanes of `lane_width`, right-hand traffic) cross at the origin. The ego drives east
along the centre of its lane (y = -lane_width / 2) at v_ref; the surrounding vehicle drives north in its lane
(x = +lane_width / 2) on the kinematic model, so the two paths cross at the conflict point
(+lane_width / 2, -lane_width / 2). At reset the ego starts `ego_distance` before the conflict point; the surrounding
vehicle gets a speed v0 and is placed so that at constant speeds it would reach the conflict point `arrival_offset`
seconds after the ego would. The default draw, -1.1 to -0.7 s, puts it 0.7 to 1.1 s ahead (it comes from the right
and has priority); the two-circle models collide when the arrivals are less than about 0.8 to 1.0 s apart
(depending on v0), so an ego
that keeps v_ref hits a vehicle keeping its speed in a little over half the draws (55.5 % of 600 seeds) and has to
give way by up to about 0.3 s.
Measured with DSAC-T at 20 000 iterations: with (-0.4, 0.4) every such draw collides unless the ego brakes for a
second or more, and it still hit every normal vehicle; with (-1.2, -0.4) it learned one fixed slow-down and hit
39 % of them (those less than 0.8 s ahead).

Its style is drawn at reset with `style_probs` and sets its acceleration while it is within `react_distance` of the
conflict point and has not passed it:
  aggressive:   +aggressive_accel up to aggressive_max_speed (passes first),
  normal:       0 (keeps its speed),
  conservative: -conservative_decel down to yield_speed, then holds it (yields); once the ego's rear is past the crossing lane, or
                after it has passed the conflict point itself, it accelerates back to v0 at resume_accel,
plus N(0, accel_noise_std^2) noise on every step, speed kept in [0, aggressive_max_speed]. The ego observes positions
and speeds only, never the style; info["style"] carries it for tests and plots.

Collision: the two-circle models of the two vehicles overlap (`geometry.vehicles_collide`, + collision_margin).
Leaving the road: the ego's centre beyond an edge of its road, |y| > lane_width. Both terminate with the penalty.
Observation: meeting_common's 10 entries with the scales OBS_SCALES below (the other object is the surrounding
vehicle). Reset options: any drawn condition (style, ego_distance, ego_lateral, ego_heading, ego_speed, sur_speed,
arrival_offset), e.g. {"style": "normal"}; fixing one leaves the other draws as the same seed would make them.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from gops_dsacd.env.env_vehicle.geometry import DEFAULT_LENGTH, DEFAULT_WIDTH, vehicles_collide
from gops_dsacd.env.env_vehicle.meeting_common import (StraightPath, VehMeetingEnv, check_range, draw_straight_road,
                                                       episode_steps, vehicle_corners)
from gops_dsacd.env.env_vehicle.vehicle_dynamics import kinematic_step

DEFAULT_EPISODE_STEPS = 100
STYLES = ("aggressive", "normal", "conservative")
STYLE_COLOURS = {"aggressive": "#d62728", "normal": "#ff7f0e", "conservative": "#2ca02c"}


class VehMeetingCrossroadEnv(VehMeetingEnv):
    # e_lon, e_lat, e_phi, e_speed, v, omega as in scenario 1; rel_x, rel_y by 20 m (the other vehicle starts 35 to
    # 40 m ahead and, with the default draws, about 20 to 33 m to the right), rel_heading (pi / 2 while it crosses)
    # by pi, rel_speed by 10 m/s
    OBS_SCALES = np.array([5.0, 2.0, 0.5, 2.0, 1.0, 0.5, 20.0, 20.0, np.pi, 10.0])
    FLAG_OPTIONS = ("style",)

    def __init__(self, lane_width: float = 3.75, v_ref: float = 8.0, dt: float = 0.1,
                 style_probs: Mapping[str, float] | None = None,
                 ego_distance_range: tuple[float, float] = (35.0, 40.0),
                 ego_lateral_range: tuple[float, float] = (-0.3, 0.3),
                 ego_heading_range: tuple[float, float] = (-0.02, 0.02),
                 ego_speed_range: tuple[float, float] = (-0.5, 0.5),
                 sur_speed_range: tuple[float, float] = (6.0, 8.0),
                 arrival_offset_range: tuple[float, float] = (-1.1, -0.7), react_distance: float = 30.0,
                 aggressive_accel: float = 3.0, aggressive_max_speed: float = 14.0, conservative_decel: float = 3.0,
                 yield_speed: float = 1.5, resume_accel: float = 1.5, accel_noise_std: float = 0.3,
                 steer_max: float = 0.25, accel_max: float = 3.0, reward_weights: Mapping[str, float] | None = None,
                 error_clips: Mapping[str, float] | None = None, collision_penalty: float = 100.0,
                 offroad_penalty: float | None = None, collision_margin: float = 0.0,
                 vehicle_length: float = DEFAULT_LENGTH, vehicle_width: float = DEFAULT_WIDTH,
                 render_mode: str | None = None, render_size: tuple[int, int] = (400, 400),
                 obs_scales: Mapping[str, float] | None = None, stall_speed: float = 1.0, stall_time: float = 0.5):
        super().__init__(v_ref=v_ref, dt=dt, steer_max=steer_max, accel_max=accel_max,
                         reward_weights=reward_weights, error_clips=error_clips, collision_penalty=collision_penalty,
                         offroad_penalty=offroad_penalty, collision_margin=collision_margin,
                         vehicle_length=vehicle_length, vehicle_width=vehicle_width, render_mode=render_mode,
                         render_size=render_size, obs_scales=obs_scales,
                         stall_speed=stall_speed, stall_time=stall_time)
        if style_probs is not None and not isinstance(style_probs, Mapping):
            raise ValueError(f"style_probs={style_probs!r}; allowed: a dict of style -> probability over "
                             f"{', '.join(STYLES)}")
        probs = {s: 1.0 / 3.0 for s in STYLES} if style_probs is None else dict(style_probs)
        for key in probs:
            if key not in STYLES:
                raise ValueError(f"unknown style_probs key {key!r}; allowed: {', '.join(STYLES)}")
        p = np.array([float(probs.get(s, 0.0)) for s in STYLES])
        if np.any(~np.isfinite(p)) or np.any(p < 0) or abs(p.sum() - 1.0) > 1e-6:
            raise ValueError(f"style_probs={style_probs!r}; allowed: non-negative probabilities summing to 1")
        self.style_probs = p / p.sum()
        positive = {"lane_width": lane_width, "react_distance": react_distance, "aggressive_accel": aggressive_accel,
                    "aggressive_max_speed": aggressive_max_speed, "conservative_decel": conservative_decel,
                    "resume_accel": resume_accel}
        for name, value in positive.items():
            if not float(value) > 0:
                raise ValueError(f"{name}={value!r}; allowed: a number > 0")
        if not 0 <= float(yield_speed) < float(aggressive_max_speed) or not float(accel_noise_std) >= 0:
            raise ValueError(f"yield_speed={yield_speed!r}, accel_noise_std={accel_noise_std!r}; allowed: "
                             f"0 <= yield_speed < aggressive_max_speed and accel_noise_std >= 0")
        self.lane_width = float(lane_width)
        self.react_distance = float(react_distance)
        self.aggressive_accel, self.aggressive_max_speed = float(aggressive_accel), float(aggressive_max_speed)
        self.conservative_decel, self.yield_speed = float(conservative_decel), float(yield_speed)
        self.resume_accel, self.accel_noise_std = float(resume_accel), float(accel_noise_std)
        self.draws = {"ego_distance": check_range("ego_distance_range", ego_distance_range),
                      "ego_lateral": check_range("ego_lateral_range", ego_lateral_range),
                      "ego_heading": check_range("ego_heading_range", ego_heading_range),
                      "ego_speed": check_range("ego_speed_range", ego_speed_range),
                      "sur_speed": check_range("sur_speed_range", sur_speed_range),
                      "arrival_offset": check_range("arrival_offset_range", arrival_offset_range)}
        low, high = self.draws["sur_speed"]
        # each style must act as named: a conservative car must have speed to shed, an aggressive one room to gain,
        # and a normal one must keep its speed under the speed cap
        if not self.yield_speed < low or not high < self.aggressive_max_speed:
            raise ValueError(f"sur_speed_range={sur_speed_range}, yield_speed={yield_speed}, aggressive_max_speed="
                             f"{aggressive_max_speed}; allowed: yield_speed < the range's low end and the high end "
                             f"< aggressive_max_speed")
        if self.draws["ego_distance"][0] <= 0 or self.v_ref + self.draws["ego_speed"][0] < 0:
            raise ValueError(f"ego_distance_range={ego_distance_range}, ego_speed_range={ego_speed_range}; allowed: "
                             f"distances > 0 and speeds (relative to v_ref={v_ref}) >= {-self.v_ref}")
        self.conflict = np.array([self.lane_width / 2, -self.lane_width / 2])
        self.sur = np.zeros(4)  # [x, y, phi, v] on the kinematic model
        self.style = "normal"
        self.sur_speed0 = 0.0
        self.sur_arrival_time: float | None = None  # first time its centre reached the conflict point

    # ------------------------------------------------------------------ reset
    def resolved_kwargs(self) -> dict[str, Any]:
        return {**super().resolved_kwargs(),
                "style_probs": {style: float(p) for style, p in zip(STYLES, self.style_probs)}}

    def _draw_conditions(self, options: dict[str, Any]) -> dict[str, Any]:
        style = STYLES[int(self.np_random.choice(len(STYLES), p=self.style_probs))]  # drawn first, always
        c = self.draw_conditions_from({k: v for k, v in options.items() if k != "style"}, self.draws)
        c["style"] = options.get("style", style)
        if c["style"] not in STYLES:
            raise ValueError(f"reset option style={c['style']!r}; allowed: {', '.join(STYLES)}")
        # as the constructor's range check: each style must be able to act as named at this speed
        if not (self.yield_speed < c["sur_speed"] < self.aggressive_max_speed and c["ego_distance"] > 0
                and self.v_ref + c["ego_speed"] >= 0):
            raise ValueError(f"reset options sur_speed={c['sur_speed']}, ego_distance={c['ego_distance']}, "
                             f"ego_speed={c['ego_speed']}; allowed: yield_speed={self.yield_speed} < sur_speed < "
                             f"aggressive_max_speed={self.aggressive_max_speed}, ego_distance > 0, ego_speed "
                             f"(relative to v_ref={self.v_ref}) >= {-self.v_ref}")
        return c

    def _setup(self, c: dict[str, Any]) -> None:
        cx, cy = self.conflict
        self.path = StraightPath(0.0, cy, 0.0)
        ego_x = cx - c["ego_distance"]
        self.ego = np.array([ego_x, cy + c["ego_lateral"], c["ego_heading"], self.v_ref + c["ego_speed"], 0.0, 0.0])
        # at constant speeds it would arrive arrival_offset after the ego (at v_ref); at least a car length away
        t_ego = c["ego_distance"] / self.v_ref
        d_sur = max(c["sur_speed"] * (t_ego + c["arrival_offset"]), self.vehicle_length)
        self.sur = np.array([cx, cy - d_sur, math.pi / 2, c["sur_speed"]])
        self.style, self.sur_speed0 = c["style"], float(c["sur_speed"])
        self.sur_arrival_time = None

    # ------------------------------------------------------------------ the surrounding vehicle
    def sur_to_conflict(self) -> float:
        """Its centre's distance to the conflict point along its heading (positive before it)."""
        return float(self.conflict[1] - self.sur[1])

    def ego_cleared(self) -> bool:
        """The ego's rear is past the far edge of the crossing lane."""
        return float(self.ego[0]) - self.vehicle_length / 2 > self.conflict[0] + self.lane_width / 2

    def sur_accel(self) -> float:
        """The style's acceleration (before noise) in the current state."""
        d, v = self.sur_to_conflict(), float(self.sur[3])
        approaching = 0.0 < d <= self.react_distance
        if self.style == "aggressive":
            return self.aggressive_accel if approaching and v < self.aggressive_max_speed else 0.0
        if self.style == "conservative":
            if approaching and not self.ego_cleared():
                # holds yield_speed from either side: a full step of braking went up to decel * dt below it, and
                # with 0 below it the step noise random-walked the speed down (to 0.69 m/s in 100 seeds)
                return min(max((self.yield_speed - v) / self.dt, -self.conservative_decel), self.resume_accel)
            return self.resume_accel if v < self.sur_speed0 else 0.0
        return 0.0

    def _move_others(self) -> None:
        a = self.sur_accel() + self.accel_noise_std * float(self.np_random.standard_normal())
        self.sur = kinematic_step(self.sur, a, 0.0, self.dt)
        self.sur[3] = min(self.sur[3], self.aggressive_max_speed)
        if self.sur_arrival_time is None and self.sur_to_conflict() <= 0.0:
            self.sur_arrival_time = (self.steps + 1) * self.dt

    def other_state(self) -> tuple[float, float, float, float]:
        return float(self.sur[0]), float(self.sur[1]), float(self.sur[2]), float(self.sur[3])

    # ------------------------------------------------------------------ events
    def _collides(self) -> bool:
        return bool(vehicles_collide(self.ego[None, :3], self.sur[None, :3], self.collision_margin,
                                     self.vehicle_length, self.vehicle_width)[0])

    def _off_road(self) -> bool:
        return abs(float(self.ego[1])) > self.lane_width

    def _scenario_info(self) -> dict[str, Any]:
        return {"style": self.style, "sur_to_conflict": self.sur_to_conflict(), "sur_speed": float(self.sur[3]),
                "sur_arrival_time": -1.0 if self.sur_arrival_time is None else self.sur_arrival_time,
                "ego_to_conflict": float(self.conflict[0] - self.ego[0])}

    # ------------------------------------------------------------------ drawing
    def _view(self) -> tuple[float, float, float, float]:
        return -45.0, 45.0, -45.0, 45.0

    def _draw_background(self, ax: Any) -> None:
        from matplotlib.patches import Polygon, Rectangle

        w = self.lane_width
        draw_straight_road(ax, "x", 0.0, w, -60, 60, lane_lines=(-w, w), dashed=(0.0,))
        draw_straight_road(ax, "y", 0.0, w, -60, 60, lane_lines=(-w, w), dashed=(0.0,))
        ax.add_patch(Rectangle((-w, -w), 2 * w, 2 * w, fc="#505050", ec="none", zorder=2.5))  # no lines inside
        ax.plot(*self.conflict, marker="x", color="yellow", ms=6, zorder=3)
        ax.add_patch(Polygon(vehicle_corners(*self.sur[:3], self.vehicle_length, self.vehicle_width), closed=True,
                             fc=STYLE_COLOURS[self.style], ec="white", lw=1.0, zorder=5))


def make_veh_meeting_crossroad(max_episode_steps: int | None = None, render_mode: str | None = None,
                               **env_kwargs: Any) -> gym.Env:
    """The env in a TimeLimit of max_episode_steps (default 100 steps of dt = 0.1 s)."""
    env = VehMeetingCrossroadEnv(render_mode=render_mode, **env_kwargs)
    return gym.wrappers.TimeLimit(env, episode_steps(max_episode_steps, DEFAULT_EPISODE_STEPS))

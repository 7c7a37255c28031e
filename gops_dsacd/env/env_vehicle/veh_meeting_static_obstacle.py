"""Scenario 1 of the paper: a static obstacle on the reference line (env_id veh_meeting_static_obstacle, gymnasium
id gops_dsacd/VehMeetingStaticObstacle-v0).

A straight two-lane road along +x, lanes of `lane_width` on either side of y = 0; the reference path is the road's
centre line y = 0 (the lane divider), followed at v_ref, so the road is symmetric about it. An obstacle box
(obstacle_length x obstacle_width, axis-aligned) stands ahead of the ego on the reference line: its distance ahead
(centre to centre) and a small lateral offset are drawn at reset. Passing on the left and on the right are equally
good, so the best policy is bimodal. Collision: either of the ego's two circles strictly overlaps the box
(`geometry.vehicle_hits_box`, + collision_margin). Leaving the road: the ego's centre beyond a road edge, |y| >
lane_width. Both terminate the episode with the penalty; the time limit (100 steps = 10 s by default) truncates it.

Observation: meeting_common's 10 entries with the scales OBS_SCALES below (the "other" object is the obstacle:
rel_heading = -phi, rel_speed = -u). Reset options: any of the drawn conditions (obstacle_distance,
obstacle_offset, ego_lateral, ego_heading, ego_speed), or {"symmetric": True}: the obstacle exactly on the
centre line at the middle of its distance range, the ego on the line at v_ref with zero heading.
"""
from __future__ import annotations

from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from gops_dsacd.env.env_vehicle.geometry import DEFAULT_LENGTH, DEFAULT_WIDTH, circle_params, vehicle_hits_box
from gops_dsacd.env.env_vehicle.meeting_common import (StraightPath, VehMeetingEnv, check_range, draw_straight_road,
                                                       episode_steps, vehicle_corners)

DEFAULT_EPISODE_STEPS = 100


class VehMeetingStaticObstacleEnv(VehMeetingEnv):
    # e_lon, e_lat, e_phi, e_speed (m, m, rad, m/s), v, omega (m/s, rad/s), rel_x, rel_y (m), rel_heading (rad),
    # rel_speed (m/s): an obstacle 30 m ahead reads 1.5, a 2.5 m swerve 1.25
    OBS_SCALES = np.array([5.0, 2.0, 0.5, 2.0, 1.0, 0.5, 20.0, 4.0, np.pi, 10.0])
    # The road, the reference line and every draw are symmetric about y = 0: mirroring the scene (y -> -y) negates
    # e_lat, e_phi, v, omega, rel_y, rel_heading and the steering angle and leaves the reward unchanged. For the
    # replay buffer's mirror augmentation (buffer_mirror_obs_signs / buffer_mirror_act_signs; tests check it).
    MIRROR_OBS_SIGNS = (1, -1, -1, 1, -1, -1, 1, -1, -1, 1)
    MIRROR_ACT_SIGNS = (-1, 1)
    FLAG_OPTIONS = ("symmetric",)

    def __init__(self, lane_width: float = 3.75, v_ref: float = 8.0, dt: float = 0.1,
                 obstacle_distance_range: tuple[float, float] = (25.0, 35.0),
                 obstacle_offset_range: tuple[float, float] = (-0.3, 0.3), obstacle_length: float = 2.0,
                 obstacle_width: float = 1.0, ego_lateral_range: tuple[float, float] = (-0.2, 0.2),
                 ego_heading_range: tuple[float, float] = (-0.02, 0.02),
                 ego_speed_range: tuple[float, float] = (-0.5, 0.5), steer_max: float = 0.25,
                 accel_max: float = 3.0, reward_weights: Mapping[str, float] | None = None,
                 error_clips: Mapping[str, float] | None = None, collision_penalty: float = 100.0,
                 offroad_penalty: float | None = None, collision_margin: float = 0.0,
                 vehicle_length: float = DEFAULT_LENGTH, vehicle_width: float = DEFAULT_WIDTH,
                 render_mode: str | None = None, render_size: tuple[int, int] = (600, 240),
                 obs_scales: Mapping[str, float] | None = None, stall_speed: float = 1.0, stall_time: float = 0.5):
        super().__init__(v_ref=v_ref, dt=dt, steer_max=steer_max, accel_max=accel_max,
                         reward_weights=reward_weights, error_clips=error_clips, collision_penalty=collision_penalty,
                         offroad_penalty=offroad_penalty, collision_margin=collision_margin,
                         vehicle_length=vehicle_length, vehicle_width=vehicle_width, render_mode=render_mode,
                         render_size=render_size, obs_scales=obs_scales,
                         stall_speed=stall_speed, stall_time=stall_time)
        for name, value in (("lane_width", lane_width), ("obstacle_length", obstacle_length),
                            ("obstacle_width", obstacle_width)):
            if not float(value) > 0:
                raise ValueError(f"{name}={value!r}; allowed: a number > 0")
        self.lane_width = float(lane_width)
        self.obstacle_size = (float(obstacle_length), float(obstacle_width))
        # "speed" is drawn relative to v_ref; the obstacle must start clear of the ego's front circle
        self.draws = {"obstacle_distance": check_range("obstacle_distance_range", obstacle_distance_range),
                      "obstacle_offset": check_range("obstacle_offset_range", obstacle_offset_range),
                      "ego_lateral": check_range("ego_lateral_range", ego_lateral_range),
                      "ego_heading": check_range("ego_heading_range", ego_heading_range),
                      "ego_speed": check_range("ego_speed_range", ego_speed_range)}
        d, r = circle_params(self.vehicle_length, self.vehicle_width)
        self.min_distance = d + r + self.obstacle_size[0] / 2 + self.collision_margin  # contact on the centre line
        if self.draws["obstacle_distance"][0] <= self.min_distance:
            raise ValueError(f"obstacle_distance_range={obstacle_distance_range}: the obstacle would touch the ego "
                             f"at the start; allowed: a low end > {self.min_distance:.3f} m (the front circle's "
                             f"reach plus half the obstacle's length and the margin)")
        if self.v_ref + self.draws["ego_speed"][0] < 0:
            raise ValueError(f"ego_speed_range={ego_speed_range} is relative to v_ref={v_ref}; allowed: a low end "
                             f">= {-self.v_ref} (no reversing start)")
        self.obstacle = (0.0, 0.0, 0.0, 0.0, 0.0)  # box (cx, cy, half_length, half_width, angle)

    def _draw_conditions(self, options: dict[str, Any]) -> dict[str, Any]:
        fixed = None
        symmetric = options.pop("symmetric", False)
        if not isinstance(symmetric, (bool, np.bool_)):
            raise ValueError(f"reset option symmetric={symmetric!r}; allowed: True or False")
        if symmetric:
            lo, hi = self.draws["obstacle_distance"]
            fixed = {"obstacle_distance": (lo + hi) / 2, "obstacle_offset": 0.0, "ego_lateral": 0.0,
                     "ego_heading": 0.0, "ego_speed": 0.0}
        c = self.draw_conditions_from(options, self.draws, fixed)
        if c["obstacle_distance"] <= self.min_distance:
            raise ValueError(f"reset option obstacle_distance={c['obstacle_distance']}; allowed: > "
                             f"{self.min_distance:.3f} m (the obstacle would touch the ego at the start)")
        if self.v_ref + c["ego_speed"] < 0:
            raise ValueError(f"reset option ego_speed={c['ego_speed']} (relative to v_ref={self.v_ref}); allowed: "
                             f">= {-self.v_ref}")
        return c

    def _setup(self, c: dict[str, Any]) -> None:
        self.path = StraightPath(0.0, 0.0, 0.0)
        self.ego = np.array([0.0, c["ego_lateral"], c["ego_heading"], self.v_ref + c["ego_speed"], 0.0, 0.0])
        half_l, half_w = self.obstacle_size[0] / 2, self.obstacle_size[1] / 2
        self.obstacle = (c["obstacle_distance"], c["obstacle_offset"], half_l, half_w, 0.0)

    def _move_others(self) -> None:  # the obstacle is static
        pass

    def other_state(self) -> tuple[float, float, float, float]:
        return self.obstacle[0], self.obstacle[1], 0.0, 0.0

    def _collides(self) -> bool:
        return bool(vehicle_hits_box(self.ego[None, :3], self.obstacle, self.collision_margin,
                                     self.vehicle_length, self.vehicle_width)[0])

    def _off_road(self) -> bool:
        return abs(float(self.ego[1])) > self.lane_width

    def _scenario_info(self) -> dict[str, Any]:
        # passed: the ego's centre is beyond the obstacle's centre (the analysis classifies the pass side there)
        return {"obstacle_passed": bool(self.ego[0] > self.obstacle[0])}

    def _view(self) -> tuple[float, float, float, float]:
        x = float(self.ego[0])
        return x - 15.0, x + 45.0, -12.0, 12.0

    def _draw_background(self, ax: Any) -> None:
        from matplotlib.patches import Polygon

        xmin, xmax, _, _ = self._view()
        w = self.lane_width
        draw_straight_road(ax, "x", 0.0, w, xmin - 5, xmax + 5, lane_lines=(-w, w), dashed=(0.0,))
        cx, cy, hl, hw, _ = self.obstacle
        ax.add_patch(Polygon(vehicle_corners(cx, cy, 0.0, 2 * hl, 2 * hw), closed=True, fc="#d62728", ec="white",
                             lw=1.0, zorder=4))


def make_veh_meeting_static_obstacle(max_episode_steps: int | None = None, render_mode: str | None = None,
                                     **env_kwargs: Any) -> gym.Env:
    """The env in a TimeLimit of max_episode_steps (default 100 steps of dt = 0.1 s)."""
    env = VehMeetingStaticObstacleEnv(render_mode=render_mode, **env_kwargs)
    return gym.wrappers.TimeLimit(env, episode_steps(max_episode_steps, DEFAULT_EPISODE_STEPS))

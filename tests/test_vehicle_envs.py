"""The vehicle-meeting envs: gymnasium's checker, seeds, the documented observation, action checks, scripted
behaviour (a swerve passes the obstacle, driving straight hits it; each style reaches the conflict point when it
should), exact state restore, rendering, both registries, and the analysis tools on scripted policies."""
from __future__ import annotations

import math
import os
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

import gops_dsacd.env.env_vehicle  # noqa: F401 - registers the gymnasium ids
from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.env.env_state import get_env_state, set_env_state
from gops_dsacd.env.env_vehicle import analysis
from gops_dsacd.env.env_vehicle.geometry import wrap_angle
from gops_dsacd.env.env_vehicle.meeting_common import OBS_NAMES, REWARD_TERMS
from gops_dsacd.env.env_vehicle.veh_meeting_crossroad import STYLES, VehMeetingCrossroadEnv
from gops_dsacd.env.env_vehicle.veh_meeting_static_obstacle import VehMeetingStaticObstacleEnv
from tests.conftest import ROOT

IDS = {"veh_meeting_static_obstacle": "gops_dsacd/VehMeetingStaticObstacle-v0",
       "veh_meeting_crossroad": "gops_dsacd/VehMeetingCrossroad-v0"}
CLASSES = {"veh_meeting_static_obstacle": VehMeetingStaticObstacleEnv, "veh_meeting_crossroad": VehMeetingCrossroadEnv}


def rollout_raw(env, actions, seed=0, options=None):
    obs, _ = env.reset(seed=seed, options=options)
    out = [obs]
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out += [obs, r, te, info["lateral_offset"]]
        if te or tr:
            break
    return out


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_and_render_modes(env_id):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the physical action box is not [-1, 1]: create_env scales it
        check_env(gym.make(IDS[env_id]).unwrapped, skip_render_check=True)
        check_env(gym.make(IDS[env_id]))  # with a spec: also builds one with render_mode="rgb_array" and renders


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_episode_and_different_seeds_differ(env_id):
    actions = np.random.default_rng(0).uniform(-1, 1, (40, 2))
    runs = [rollout_raw(create_env(env_id=env_id), actions, seed) for seed in (3, 3, 4)]
    for x, y in zip(runs[0], runs[1]):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(runs[0][0], runs[2][0])


@pytest.mark.parametrize("env_id", IDS)
def test_observation_matches_the_documented_table(env_id):
    env = create_env(env_id=env_id)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (len(OBS_NAMES),) == env.observation_space.shape and obs.dtype == np.float32
    assert CLASSES[env_id].OBS_SCALES.shape == (len(OBS_NAMES),)
    # docs/environments.md has one table row "| i | name | ..." per entry under each env's heading
    with open(os.path.join(ROOT, "docs", "environments.md")) as f:
        section = f.read().split(f"### {env_id}")[1].split("\n### ")[0].split("\n## ")[0]
    rows = re.findall(r"^\| (\d+) \| `(\w+)` \|", section, flags=re.M)
    assert [int(i) for i, _ in rows] == list(range(len(OBS_NAMES)))
    assert tuple(name for _, name in rows) == OBS_NAMES


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions_raise_and_out_of_range_actions_are_clipped_and_counted(env_id):
    raw = gym.make(IDS[env_id]).unwrapped
    raw.reset(seed=0)
    with pytest.raises(ValueError, match=r"action \[nan, 0.0\].*NaN or infinite"):
        raw.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="action .*shape"):
        raw.step(np.zeros(3))
    with pytest.raises(ValueError, match=r"^action None; allowed: shape \(2,\)"):  # was "action nan has shape ()"
        raw.step(None)
    high = raw.action_space.high.astype(np.float64)
    twin = gym.make(IDS[env_id]).unwrapped
    twin.reset(seed=0)
    *_, info = raw.step(np.array([10.0, -10.0]))
    *_, info_twin = twin.step(np.array([high[0], -high[1]]))
    assert info["action_clipped"] == 2 and info_twin["action_clipped"] == 0
    np.testing.assert_array_equal(raw.ego, twin.ego)  # clipped to the bound
    wrapped = create_env(env_id=env_id)
    wrapped.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite action"):
        wrapped.step(np.array([np.inf, 0.0]))
    with pytest.raises(ValueError, match=rf"action of shape \(3,\) given to {type(raw).__name__}; allowed"):
        wrapped.step(np.zeros(3))  # the env's class, not "<TimeLimit<...Env instance>>"
    assert wrapped.step(np.array([1.5, 0.0]))[-1]["action_clipped"] == 1
    assert wrapped.step(np.array([1.0, 0.0]))[-1]["action_clipped"] == 0


def test_reward_is_minus_the_info_terms_and_collision_is_penalised():
    env = create_env(env_id="veh_meeting_static_obstacle")
    env.reset(seed=1, options={"symmetric": True})
    total_terms = []
    while True:
        _, r, te, tr, info = env.step(np.array([0.0, 0.0]))
        terms = sum(info[f"cost_{k}"] for k in REWARD_TERMS)
        assert r == pytest.approx(-terms - info["penalty"], abs=1e-12) and 0 <= terms < 2.3
        total_terms.append(terms)
        if te or tr:
            break
    assert te and info["collision"] and not info["off_road"] and info["penalty"] == 100.0


@pytest.mark.parametrize("env_id", list(CLASSES))
def test_obs_scales_divide_the_named_entries_only_and_bad_ones_are_refused(env_id):
    cls = CLASSES[env_id]
    plain, scaled = cls(), cls(obs_scales={"e_lat": 0.5, "e_phi": 0.1})
    o0, _ = plain.reset(seed=4)
    o1, _ = scaled.reset(seed=4)
    lat, phi = OBS_NAMES.index("e_lat"), OBS_NAMES.index("e_phi")
    np.testing.assert_allclose(o1[lat], o0[lat] * cls.OBS_SCALES[lat] / 0.5, rtol=1e-6)
    np.testing.assert_allclose(o1[phi], np.clip(o0[phi] * cls.OBS_SCALES[phi] / 0.1, -5, 5), rtol=1e-6)
    others = [i for i in range(len(OBS_NAMES)) if i not in (lat, phi)]
    np.testing.assert_array_equal(o1[others], o0[others])
    assert scaled.resolved_kwargs()["obs_scales"]["e_lat"] == 0.5  # recorded, so config.json rebuilds it
    assert plain.resolved_kwargs()["obs_scales"] == dict(zip(OBS_NAMES, map(float, cls.OBS_SCALES)))
    with pytest.raises(ValueError, match=r"obs_scales\['e_lat'\]=0.0; allowed: a finite number > 0"):
        cls(obs_scales={"e_lat": 0.0})
    with pytest.raises(ValueError, match=r"obs_scales\['e_phi'\]=-1.0; allowed: a finite number > 0"):
        cls(obs_scales={"e_phi": -1.0})
    with pytest.raises(ValueError, match="unknown obs_scales key 'lat'; allowed: e_lon, e_lat"):
        cls(obs_scales={"lat": 1.0})


def test_stalled_flags_an_ego_below_stall_speed_for_stall_time_and_a_lane_keeper_never():
    env = VehMeetingCrossroadEnv()
    env.reset(seed=0)
    flags, speeds = [], []
    for _ in range(60):  # full braking from about 8 m/s: below 1 m/s after about 2.4 s, standing from about 2.7 s
        info = env.step(np.array([0.0, -3.0]))[-1]
        flags.append(info["stalled"])
        speeds.append(env.ego[3])
    first_slow = next(k for k, u in enumerate(speeds) if u < 1.0)
    assert not any(flags[:first_slow + 4]) and all(flags[first_slow + 4:])  # 5 steps of 0.1 s in a row
    env.reset(seed=0, options={"ego_speed": -env.v_ref})  # a standing start: a count kept from before would flag
    assert [env.step(np.zeros(2))[-1]["stalled"] for _ in range(5)] == [False] * 4 + [True]  # at once; reset clears it
    # "in a row": a slow run of 3 steps, broken by speeding up past stall_speed, then a slow run of 5 or more; the
    # flag is exactly "the last 5 speeds below 1 m/s" (a count that only grew would flag at the 2nd slow step after)
    env.reset(seed=0, options={"ego_speed": 1.05 - env.v_ref})
    row_flags, row_speeds = [], []
    for accel in [-1.0] * 3 + [3.0] * 2 + [-3.0] * 8:
        info = env.step(np.array([0.0, accel]))[-1]
        row_flags.append(info["stalled"])
        row_speeds.append(env.ego[3])
    slow = [u < 1.0 for u in row_speeds]
    assert slow[:4] == [True, True, True, False] and sum(slow) >= 8  # the sequence is what this check needs
    assert row_flags == [k >= 4 and all(slow[k - 4:k + 1]) for k in range(len(slow))]
    assert any(row_flags) and not any(row_flags[:slow.index(False) + 5])
    short = VehMeetingCrossroadEnv(stall_time=0.2, stall_speed=3.0)
    short.reset(seed=0)
    short_flags = [short.step(np.array([0.0, -3.0]))[-1]["stalled"] for _ in range(30)]
    assert short_flags.index(True) < flags.index(True)
    keeper = create_env(env_id="veh_meeting_crossroad")
    run = analysis.rollout(keeper, analysis.scripted_yield(keeper), seed=1)
    assert not run["stalled"] and not run["collision"]
    for bad in ({"stall_speed": -1.0}, {"stall_time": 0.0}, {"stall_speed": float("nan")}):
        with pytest.raises(ValueError, match=f"{next(iter(bad))}=.*; allowed: a finite number"):
            VehMeetingStaticObstacleEnv(**bad)
    # a value that is no number names its key too (float() alone said "could not convert string to float")
    for bad, needle in (({"stall_time": None}, r"stall_time=None; allowed: a number"),
                        ({"obs_scales": {"e_lat": "abc"}}, r"obs_scales\['e_lat'\]='abc'; allowed: a number"),
                        ({"reward_weights": {"lateral": "x"}}, r"reward_weights\['lateral'\]='x'; allowed: a number"),
                        ({"v_ref": "fast"}, r"v_ref='fast'; allowed: a number"),
                        ({"collision_penalty": True}, r"collision_penalty=True; allowed: a number")):
        with pytest.raises(ValueError, match=needle):
            VehMeetingCrossroadEnv(**bad)


def test_lateral_abs_term_is_off_by_default_and_costs_the_clipped_absolute_offset():
    steer = np.array([0.05, 0.0])  # drifts off the lane centre, so e_lat grows step by step
    plain, weighted = VehMeetingCrossroadEnv(), VehMeetingCrossroadEnv(reward_weights={"lateral_abs": 2.0})
    plain.reset(seed=3)
    weighted.reset(seed=3)
    for _ in range(15):
        _, r0, *_, info0 = plain.step(steer)
        _, r1, *_, info1 = weighted.step(steer)
        assert info0["cost_lateral_abs"] == 0.0
        expected = 2.0 * min(abs(info1["e_lat"]), 3.0)
        assert info1["cost_lateral_abs"] == pytest.approx(expected, abs=1e-12) and expected > 0
        assert r1 == pytest.approx(r0 - expected, abs=1e-12)  # same dynamics, the one extra term
    clipped = VehMeetingCrossroadEnv(reward_weights={"lateral_abs": 1.0}, error_clips={"lateral": 0.01})
    clipped.reset(seed=3)
    for _ in range(15):
        info = clipped.step(steer)[-1]
    assert abs(info["e_lat"]) > 0.01 and info["cost_lateral_abs"] == pytest.approx(0.01)


def test_unknown_keys_and_bad_values_are_named():
    with pytest.raises(ValueError, match="unknown reward_weights key 'lat'"):
        VehMeetingStaticObstacleEnv(reward_weights={"lat": 1.0})
    with pytest.raises(ValueError, match="obstacle_distance_range"):
        VehMeetingStaticObstacleEnv(obstacle_distance_range=(2.0, 3.0))
    with pytest.raises(ValueError, match="unknown style_probs key 'calm'"):
        VehMeetingCrossroadEnv(style_probs={"calm": 1.0})
    with pytest.raises(ValueError, match="style_probs"):
        VehMeetingCrossroadEnv(style_probs={"aggressive": 0.5, "normal": 0.2})
    env = VehMeetingCrossroadEnv()
    with pytest.raises(ValueError, match="unknown reset option key 'speed'"):
        env.reset(seed=0, options={"speed": 3.0})
    with pytest.raises(ValueError, match="style='wild'"):
        env.reset(seed=0, options={"style": "wild"})
    # reset options get the constructor's rules: a speed no style can act on, a start off the road or in contact
    for speed in (20.0, 1.0):  # above the aggressive cap / below the yield speed
        with pytest.raises(ValueError, match=r"allowed: yield_speed=.* < sur_speed < aggressive_max_speed"):
            env.reset(seed=0, options={"sur_speed": speed, "style": "normal"})
    with pytest.raises(ValueError, match="start the ego off the road"):
        VehMeetingStaticObstacleEnv().reset(seed=0, options={"ego_lateral": 5.0})
    with pytest.raises(ValueError, match="start the ego in a collision"):
        VehMeetingCrossroadEnv(collision_margin=1.0).reset(
            seed=0, options={"ego_distance": 0.1, "arrival_offset": -0.5, "sur_speed": 8.0, "style": "normal"})
    env.reset(seed=0)  # the env stays usable after a refused reset
    env.step(np.zeros(2))


@pytest.mark.parametrize("kwargs, names", [
    (dict(yield_speed=10.0), "yield_speed"),  # a conservative car slower than this would never brake
    (dict(sur_speed_range=(15.0, 16.0)), "aggressive_max_speed"),  # the cap would slow a normal car
    (dict(aggressive_max_speed=5.0), "aggressive_max_speed"),  # an aggressive car slower than a normal one
    (dict(collision_margin=float("nan")), "collision_margin"),
    (dict(collision_margin=-4.0), "collision_margin"),
    (dict(collision_penalty=-100.0), "collision_penalty"),
    (dict(offroad_penalty=float("nan")), "offroad_penalty"),
    (dict(style_probs=[0.5, 0.5, 0.0]), "style_probs"),
    (dict(ego_speed_range=(-9.0, 0.0)), "ego_speed_range"),
])
def test_crossroad_refuses_settings_that_break_its_styles_or_its_collision_test(kwargs, names):
    with pytest.raises(ValueError, match=names):
        VehMeetingCrossroadEnv(**kwargs)


def test_static_obstacle_refuses_a_start_inside_the_front_circle_and_bad_reset_options():
    # the front circle reaches d + r = 1.2 + 1.56 m ahead: an obstacle of length 2 at 3.5 m already touches it
    with pytest.raises(ValueError, match="obstacle_distance_range.*3.762"):
        VehMeetingStaticObstacleEnv(obstacle_distance_range=(3.5, 3.5))
    ok = VehMeetingStaticObstacleEnv(obstacle_distance_range=(3.8, 3.8))
    ok.reset(seed=0, options={"ego_lateral": 0.0, "ego_heading": 0.0})
    assert not ok._collides()
    env = VehMeetingStaticObstacleEnv()
    for options, match in (({"ego_speed": -20.0}, "ego_speed"), ({"ego_speed": "fast"}, "ego_speed='fast'"),
                           ({"obstacle_distance": 2.0}, "obstacle_distance"), ({"symmetric": "no"}, "symmetric"),
                           ({"obstacle_offset": float("inf")}, "obstacle_offset")):
        with pytest.raises(ValueError, match=match):
            env.reset(seed=0, options=options)
    with pytest.raises(ValueError, match="allowed: .*symmetric"):
        env.reset(seed=0, options={"speed": 1.0})
    crossroad = VehMeetingCrossroadEnv()
    with pytest.raises(ValueError, match="sur_speed"):
        crossroad.reset(seed=0, options={"sur_speed": -3.0})
    with pytest.raises(ValueError, match="allowed: .*style"):
        crossroad.reset(seed=0, options={"speed": 1.0})


@pytest.mark.parametrize("env_id", IDS)
def test_step_and_render_before_reset_raise_and_actions_of_another_shape_raise(env_id):
    env = CLASSES[env_id](render_mode="rgb_array")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    with pytest.raises(RuntimeError, match="reset"):
        env.render()
    env.reset(seed=0)
    for bad in ([[0.1], [1.0]], [[0.1, 1.0]], [0.1, 1.0, 0.0]):
        with pytest.raises(ValueError, match="shape"):
            env.step(np.array(bad))
    steer_max = 0.7
    env = CLASSES[env_id](steer_max=steer_max)  # not a float32 number: its box bound is 0.69999999
    env.reset(seed=0)
    assert env.step(np.array([steer_max, 0.0]))[4]["action_clipped"] == 0
    assert env.step(np.array([steer_max + 1e-6, 0.0]))[4]["action_clipped"] == 1
    # bounds that round UP in float32 (0.3 -> 0.30000001): the wrapper's unit action of 1 lands on that bound
    wrapped = create_env(env_id=env_id, env_kwargs={"steer_max": 0.3, "accel_max": 2.7})
    wrapped.reset(seed=0)
    assert wrapped.step(np.array([1.0, 1.0]))[4]["action_clipped"] == 0
    assert wrapped.step(np.array([1.5, -2.0]))[4]["action_clipped"] == 2  # counted once, by the wrapper


@pytest.mark.parametrize("make", ["make_veh_meeting_static_obstacle", "make_veh_meeting_crossroad"])
def test_max_episode_steps_zero_or_fractional_is_refused(make):
    from gops_dsacd.env.env_vehicle import veh_meeting_crossroad, veh_meeting_static_obstacle
    factory = getattr(veh_meeting_static_obstacle, make, None) or getattr(veh_meeting_crossroad, make)
    assert factory(max_episode_steps=7)._max_episode_steps == 7 and factory()._max_episode_steps == 100
    for bad in (0, 2.5, -1):
        with pytest.raises(ValueError, match="max_episode_steps"):
            factory(max_episode_steps=bad)


@pytest.mark.parametrize("side", [1, -1])
def test_scripted_swerve_passes_and_driving_straight_collides(side):
    env = create_env(env_id="veh_meeting_static_obstacle")
    for seed in range(4):
        run = analysis.rollout(env, analysis.scripted_swerve(env, side), seed)
        assert not run["collision"] and not run["off_road"] and run["info"]["obstacle_passed"]
        assert run["rew"].size == 100 and analysis.classify_pass(run, env.unwrapped.obstacle) == \
            ("left" if side > 0 else "right")
        assert run["return"] > -40.0
        straight = analysis.rollout(env, analysis.scripted_swerve(env, 0), seed)
        assert straight["collision"] and straight["return"] < -100.0
        assert analysis.classify_pass(straight, env.unwrapped.obstacle) == "failure"


def test_symmetric_start_is_symmetric():
    env = VehMeetingStaticObstacleEnv()
    obs, info = env.reset(seed=5, options={"symmetric": True})
    c = info["conditions"]
    assert c["obstacle_offset"] == c["ego_lateral"] == c["ego_heading"] == c["ego_speed"] == 0.0
    assert c["obstacle_distance"] == 30.0 and obs[1] == obs[7] == 0.0
    # mirrored steering gives mirrored trajectories
    left = rollout_raw(VehMeetingStaticObstacleEnv(), [np.array([0.05, 0.0])] * 20, 0, {"symmetric": True})
    right = rollout_raw(VehMeetingStaticObstacleEnv(), [np.array([-0.05, 0.0])] * 20, 0, {"symmetric": True})
    assert left[-1] == pytest.approx(-right[-1], abs=1e-12) and left[-1] > 1.0


def test_static_obstacle_is_symmetric_under_its_declared_mirror_signs():
    """The signs the replay buffer's mirror augmentation uses: a mirrored start and mirrored actions give mirrored
    observations and the same rewards and flags, step by step, off the centre line too."""
    obs_signs = np.array(VehMeetingStaticObstacleEnv.MIRROR_OBS_SIGNS, dtype=np.float32)
    act_signs = np.array(VehMeetingStaticObstacleEnv.MIRROR_ACT_SIGNS)
    assert obs_signs.size == len(OBS_NAMES) and act_signs.size == 2
    start = {"obstacle_distance": 27.0, "obstacle_offset": 0.2, "ego_lateral": -0.15, "ego_heading": 0.01,
             "ego_speed": 0.3}
    mirrored = {**start, "obstacle_offset": -0.2, "ego_lateral": 0.15, "ego_heading": -0.01}
    rng = np.random.default_rng(0)
    actions = [np.array([0.12, 1.0]) * rng.uniform(-1, 1, 2) + np.array([0.04, 0.0]) for _ in range(60)]
    a_env, b_env = VehMeetingStaticObstacleEnv(), VehMeetingStaticObstacleEnv()
    oa, _ = a_env.reset(seed=0, options=start)
    ob, _ = b_env.reset(seed=0, options=mirrored)
    assert np.allclose(ob, oa * obs_signs, atol=1e-6) and abs(oa[1]) > 0.01
    steps = 0
    for act in actions:
        oa, ra, ta, _, ia = a_env.step(act)
        ob, rb, tb, _, ib = b_env.step(act * act_signs)
        assert np.allclose(ob, oa * obs_signs, atol=1e-5) and rb == pytest.approx(ra, abs=1e-9) and ta == tb
        steps += 1
        if ta:
            break
    assert steps >= 20 and np.abs(oa[[1, 2, 4, 5, 7, 8]]).max() > 0.05  # it went somewhere asymmetric


def test_styles_reach_the_conflict_point_in_order():
    arrival = {}
    for style in STYLES:
        env = VehMeetingCrossroadEnv()
        env.reset(seed=2, options={"style": style, "arrival_offset": 0.0})
        for _ in range(300):  # the ego brakes to a stop far before the crossing: no collision, no clearing
            *_, info = env.step(np.array([0.0, -3.0]))
            if info["sur_arrival_time"] > 0:
                break
        assert not info["collision"]
        arrival[style] = info["sur_arrival_time"]
    nominal = env.conditions["ego_distance"] / env.v_ref  # normal keeps its speed: it arrives when the ego would have
    assert arrival["normal"] == pytest.approx(nominal, abs=0.3)
    assert arrival["aggressive"] < arrival["normal"] - 0.8
    assert arrival["conservative"] > arrival["normal"] + 3.0


def test_a_conservative_car_brakes_to_yield_speed_and_no_lower_and_wrap_angle_keeps_angles_in_range():
    """A full step of braking went below yield_speed (1.45 instead of 1.5 m/s without noise)."""
    env = VehMeetingCrossroadEnv(accel_noise_std=0.0)
    env.reset(seed=2, options={"style": "conservative", "arrival_offset": 0.0})
    speeds = []
    for _ in range(60):  # the ego brakes to a stop far before the crossing: the car stays yielding
        *_, info = env.step(np.array([0.0, -3.0]))
        speeds.append(info["sur_speed"])
    assert min(speeds) == pytest.approx(env.yield_speed, abs=1e-12) and speeds[-1] == pytest.approx(env.yield_speed)
    a = np.random.default_rng(0).uniform(-3.0, 3.0, 1000)
    assert np.array_equal(wrap_angle(a), a) and wrap_angle(np.pi) == np.pi and wrap_angle(-np.pi) == np.pi
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)


def test_a_yielding_conservative_car_holds_yield_speed_under_the_noise():
    """With 0 acceleration below yield_speed the step noise random-walked the speed down while it yielded (over
    these 100 seeds a mean of 1.37 m/s after the braking transient, 0.69 at the lowest); the style's feedback now
    holds it from either side."""
    env = VehMeetingCrossroadEnv()  # default accel_noise_std 0.3: about 0.03 m/s per step
    speeds = []
    for seed in range(100):
        env.reset(seed=seed, options={"style": "conservative", "arrival_offset": 0.0})
        for t in range(100):  # the ego brakes to a stop far before the crossing: the car keeps yielding
            *_, info = env.step(np.array([0.0, -3.0]))
            if t >= 40 and 0.0 < info["sur_to_conflict"] <= env.react_distance:  # after the braking transient
                speeds.append(info["sur_speed"])
    speeds = np.array(speeds)
    assert len(speeds) > 1000
    assert abs(speeds.mean() - env.yield_speed) < 0.01 and speeds.min() > env.yield_speed - 0.2


def test_crossroad_keeping_speed_meets_normal_and_yielding_avoids_it():
    env = create_env(env_id="veh_meeting_crossroad")
    keep = lambda obs: analysis._lane_keep(analysis._unscale(obs, env), env)  # noqa: E731
    for seed in range(3):
        for style in STYLES:
            options = {"style": style, "arrival_offset": -0.6}  # inside the collision window of about +/- 0.95 s
            run = analysis.rollout(env, keep, seed, options)
            assert run["collision"] == (style == "normal"), (seed, style)
            assert not analysis.rollout(env, analysis.scripted_yield(env), seed, options)["collision"]
    far = analysis.rollout(env, keep, 0, {"style": "normal", "arrival_offset": -1.15})
    assert not far["collision"]  # a normal vehicle far enough ahead needs no reaction


def test_style_draws_follow_the_probabilities_and_fixing_one_keeps_the_other_draws():
    env = VehMeetingCrossroadEnv(style_probs={"aggressive": 0.0, "normal": 0.25, "conservative": 0.75})
    styles = [env.reset(seed=s)[1]["style"] for s in range(400)]
    assert "aggressive" not in styles and 0.65 < styles.count("conservative") / 400 < 0.85
    free = env.reset(seed=7)[1]["conditions"]
    fixed = env.reset(seed=7, options={"style": "aggressive", "sur_speed": 6.5})[1]["conditions"]
    assert fixed["style"] == "aggressive" and fixed["sur_speed"] == 6.5
    assert {k: v for k, v in fixed.items() if k not in ("style", "sur_speed")} == \
        {k: v for k, v in free.items() if k not in ("style", "sur_speed")}


@pytest.mark.parametrize("env_id", IDS)
def test_env_state_restore_continues_identically(env_id):
    rng = np.random.default_rng(1)
    env = create_env(env_id=env_id, render_mode="rgb_array")
    env.reset(seed=3)
    for _ in range(15):
        env.step(rng.uniform(-0.3, 0.3, 2))
    env.render()  # a figure exists now; the snapshot must not carry it
    state = get_env_state(env)
    acts = rng.uniform(-0.3, 0.3, (40, 2))
    first = [env.step(a)[:3] for a in acts]
    other = create_env(env_id=env_id, render_mode="rgb_array")
    other.reset(seed=99)
    set_env_state(other, state)
    second = [other.step(a)[:3] for a in acts]
    for (o1, r1, t1), (o2, r2, t2) in zip(first, second):
        assert np.array_equal(o1, o2) and r1 == r2 and t1 == t2
    assert other.render().shape == env.render().shape


@pytest.mark.parametrize("env_id", IDS)
def test_a_state_saved_before_a_reward_entry_existed_restores_and_steps_as_without_the_term(env_id):
    """A checkpoint from before lateral_abs (2026-12-25) holds a weights table without it: its resume stopped with a
    KeyError at the first step. The restore fills the entry with its default, which is the old behaviour."""
    env = create_env(env_id=env_id)
    env.reset(seed=3)
    state = get_env_state(env)
    del state["attrs"]["weights"]["lateral_abs"]  # as an older version saved it
    acts = np.random.default_rng(2).uniform(-0.3, 0.3, (20, 2))
    first = [env.step(a)[:3] for a in acts]
    other = create_env(env_id=env_id)
    other.reset(seed=99)
    set_env_state(other, state)
    assert other.unwrapped.weights["lateral_abs"] == 0.0
    second = [other.step(a)[:3] for a in acts]
    assert all(np.array_equal(o1, o2) and r1 == r2 for (o1, r1, _), (o2, r2, _) in zip(first, second))


@pytest.mark.parametrize("env_id", IDS)
def test_rgb_array_render_and_both_registries(env_id):
    env = create_env(env_id=env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0
    assert create_env(env_id=env_id).render() is None
    made = gym.make(IDS[env_id])
    assert isinstance(made.unwrapped, CLASSES[env_id]) and made.spec.max_episode_steps == 100
    short = create_env(env_id=env_id, max_episode_steps=7)
    short.reset(seed=0)
    steps = [short.step(np.zeros(2))[3] for _ in range(7)]
    assert steps == [False] * 6 + [True]
    gops_dsacd.env.env_vehicle.register_gymnasium_envs()  # idempotent


def test_static_obstacle_analysis_classifies_and_plots(tmp_path):
    env = create_env(env_id="veh_meeting_static_obstacle")
    sides = iter([1, -1, 0])
    policies = {1: analysis.scripted_swerve(env, 1), -1: analysis.scripted_swerve(env, -1),
                0: analysis.scripted_swerve(env, 0)}
    current = {"side": 1}

    def policy(obs):  # a new side at every episode start (rel_x at its start value)
        if env.unwrapped.steps == 0:
            current["side"] = next(sides)
        return policies[current["side"]](obs)

    result = analysis.static_obstacle_runs(env, policy, 3)
    assert result["counts"] == {"left": 1, "right": 1, "failure": 1}
    analysis.write_static_obstacle_csv(result, str(tmp_path / "runs.csv"))
    analysis.plot_static_obstacle(result, str(tmp_path / "trajectories.png"))
    assert (tmp_path / "trajectories.png").stat().st_size > 0
    assert len((tmp_path / "runs.csv").read_text().splitlines()) == 4


def test_drawn_start_runs_compare_each_pass_with_the_shorter_way_round(tmp_path):
    assert analysis.away_side(0.2) == "right" and analysis.away_side(-0.1) == "left"
    assert analysis.away_side(0.0) == "none"  # the symmetric start has no shorter side
    env = create_env(env_id="veh_meeting_static_obstacle")
    left, right = analysis.scripted_swerve(env, 1), analysis.scripted_swerve(env, -1)
    fixed = analysis.static_obstacle_runs(env, left, 8, seed=analysis.FRESH_SEED, drawn=True)
    sides = [r["away"] for r in fixed["runs"]]
    assert fixed["counts"] == {"left": 8, "right": 0, "failure": 0} and fixed["drawn"] and fixed["obstacle"] is None
    assert 0 < sides.count("left") < 8 and fixed["away"] == sides.count("left")  # both sides among the draws
    assert len({r["obstacle"] for r in fixed["runs"]}) == 8  # each run beside its own drawn obstacle

    def follow(obs):  # the shorter way round, from the drawn conditions
        c = env.unwrapped.conditions
        return (left if analysis.away_side(c["obstacle_offset"]) == "left" else right)(obs)

    following = analysis.static_obstacle_runs(env, follow, 8, seed=analysis.FRESH_SEED, drawn=True)
    assert following["away"] == 8 and following["counts"]["left"] == sides.count("left")
    assert [r["away"] for r in following["runs"]] == sides  # the same seeds draw the same starts
    analysis.write_static_obstacle_csv(following, str(tmp_path / "runs.csv"))
    lines = (tmp_path / "runs.csv").read_text().splitlines()
    assert lines[0].endswith(",obstacle_x,obstacle_y,away_side") and len(lines) == 9
    analysis.plot_static_obstacle(following, str(tmp_path / "drawn.png"))
    assert (tmp_path / "drawn.png").stat().st_size > 0
    symmetric = analysis.static_obstacle_runs(env, left, 1)
    assert "away" not in symmetric and "away" not in symmetric["runs"][0] and symmetric["obstacle"] is not None


def test_crossroad_analysis_per_style_and_critic_plots(tmp_path):
    import torch

    env = create_env(env_id="veh_meeting_crossroad")
    result = analysis.crossroad_runs(env, analysis.scripted_yield(env), 2, seed=0, gamma=0.99)
    for style in STYLES:
        v = result["styles"][style]
        assert v["collision_rate"] == 0.0 and 0.0 <= v["steady_lateral_error_cm"] < 10.0
        assert v["discounted_returns"].shape == (2,) and v["mean_return"] < 0
        # the start returns run on past the 100-step limit (the critic bootstraps there): a further cost
        assert np.all(v["discounted_returns"] < v["discounted_returns_episode"])
        for r in v["runs"]:
            assert r["discounted_return_episode"] == pytest.approx(float(np.sum(r["rew"] * 0.99 ** np.arange(100))))
    assert {r["info"]["style"] for r in result["styles"]["normal"]["runs"]} == {"normal"}
    starts = [r["x"][0] for v in result["styles"].values() for r in v["runs"]]
    assert len(set(starts)) == 1  # one start state for every run

    class Gaussian(torch.nn.Module):
        def forward(self, obs, act):
            return torch.tensor([[-20.0, 5.0]])

    class Networks:
        q1 = Gaussian()

    critic = analysis.critic_return_distribution(Networks(), "ActionValueDistri", result["start_obs"],
                                                 result["start_act"], reward_scale=0.5)
    assert critic == {"kind": "gaussian", "mean": -40.0, "std": 10.0}

    class Scalar(torch.nn.Module):  # SAC's or TD3's ActionValue: [B]
        def forward(self, obs, act):
            return torch.tensor([-6.0])

    point = analysis.critic_return_distribution(type("N", (), {"q1": Scalar()})(), "ActionValue",
                                                result["start_obs"], result["start_act"], reward_scale=2.0)
    assert point == {"kind": "point", "value": -3.0, "mean": -3.0}
    analysis.plot_return_distribution(point, result, str(tmp_path / "r3.png"))
    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet

    Networks.q1 = DiffusionValueNet(len(OBS_NAMES), 2, hidden_sizes=(8,), num_steps=3, ddim_steps=2)
    dvn = analysis.critic_return_distribution(Networks(), "DiffusionValueNet", result["start_obs"],
                                              result["start_act"], reward_scale=1.0, n=50)
    assert dvn["kind"] == "samples" and dvn["samples"].shape == (50,) and np.all(np.isfinite(dvn["samples"]))
    o, a = (torch.as_tensor(v, dtype=torch.float32)[None] for v in (result["start_obs"], result["start_act"]))
    assert dvn["estimate"] == pytest.approx(float(Networks.q1(o, a)))  # the mean head: the Q the actor follows
    analysis.write_crossroad_csv(result, str(tmp_path / "styles.csv"))
    analysis.plot_crossroad(result, str(tmp_path / "t.png"), str(tmp_path / "s.png"))
    analysis.plot_return_distribution(critic, result, str(tmp_path / "r.png"))
    analysis.plot_return_distribution({"kind": "samples", "samples": np.linspace(-60, -10, 50), "mean": -35.0},
                                      result, str(tmp_path / "r2.png"))
    for name in ("styles.csv", "t.png", "s.png", "r.png", "r2.png"):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.parametrize("algorithm,env_id,script", [
    ("DSACT", "veh_meeting_static_obstacle", "analyze_static_obstacle.py"),
    ("DSACD", "veh_meeting_crossroad", "analyze_crossroad.py")])
def test_example_run_analyses_on_a_tiny_trained_run(tmp_path, capsys, algorithm, env_id, script):
    import runpy

    from gops_dsacd.train import train
    from tests.conftest import pendulum_kwargs

    over = dict(policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", value_func_type="DIFFUSION",
                value_func_name="DiffusionValueNet", policy_num_steps=3, value_num_steps=3, value_ddim_steps=2,
                policy_hidden_activation="mish", value_hidden_activation="mish", entropy_num_samples=20) \
        if algorithm == "DSACD" else {}
    kw = pendulum_kwargs(algorithm, str(tmp_path / "run"), env_id=env_id, max_iteration=4, buffer_warm_size=40,
                         replay_batch_size=16, eval_interval=4, apprfunc_save_interval=4, max_episode_steps=40,
                         **over)
    folder = train(kw)["save_folder"]
    run = runpy.run_path(os.path.join(ROOT, "example_run", script))
    out = str(tmp_path / "out")
    if script == "analyze_static_obstacle.py":
        result = run["main"]([folder, "--runs", "3", "--out", out])
        assert sum(result["counts"].values()) == 3
        sampled, mode = run["main"]([folder, "--runs", "1"]), run["main"]([folder, "--runs", "1", "--deterministic"])
        assert mode["out_dir"] == sampled["out_dir"] + "_deterministic"  # the two modes do not overwrite
        other_seed = run["main"]([folder, "--runs", "1", "--seed", "3"])  # nor do other seeds (they did)
        assert other_seed["out_dir"] == sampled["out_dir"] + "_seed3"
        summary = open(os.path.join(other_seed["out_dir"], "summary.csv")).read().splitlines()
        assert summary[0].endswith(",starts,runs,seed") and summary[1].endswith(",symmetric,1,3")
        drawn = run["main"]([folder, "--runs", "2", "--starts", "drawn"])
        assert drawn["out_dir"] == sampled["out_dir"] + "_drawn" and drawn["drawn"] and 0 <= drawn["away"] <= 2
        assert "from drawn starts" in capsys.readouterr().out
        names = ("runs.csv", "summary.csv", "trajectories.png")
        every = run["main"]([folder, "--runs", "2", "--iteration", "all", "--out", str(tmp_path / "all")])
        from gops_dsacd.utils.policy_runner import saved_iterations
        assert [r["iteration"] for r in every["rows"]] == saved_iterations(folder) and len(every["rows"]) >= 1
        assert all(r["left"] + r["right"] + r["failure"] == 2 for r in every["rows"])
        both = sum(min(r["left"], r["right"]) >= 0.3 for r in every["rows"])  # 15 % of 2 runs: one on each side
        share = run["has_both_families"]  # the threshold itself, where it differs from "one pass on each side"
        assert share(8, 42, 50) and share(42, 8, 50) and not share(7, 43, 50) and not share(1, 49, 50)
        assert share(15, 15, 100) and not share(14, 80, 100) and share(3, 3, 20) and not share(2, 18, 20)
        assert f"{both} with both families (each side in at least 15 % of the runs;" in capsys.readouterr().out
        lines = (tmp_path / "all" / "families.csv").read_text().splitlines()
        assert lines[0].startswith("iteration,left,right,failure") and len(lines) == len(every["rows"]) + 1
        assert (tmp_path / "all" / "families.png").stat().st_size > 0
        with pytest.raises(SystemExit):  # argparse's error: a value that is no saved iteration's name
            run["main"]([folder, "--iteration", "latest"])
    else:
        result = run["main"]([folder, "--runs", "1", "--critic_samples", "30", "--out", out])
        assert result["critic"]["kind"] == "samples" and set(result["styles"]) == set(STYLES)
        # DSAC-D's critic learns the target policy's return: its comparison runs that policy, not the analysed one
        assert result["critic_policy"] == "the target policy" and result["critic_runs"] is not result
        # the critic's law is at one action: its runs all take it first (a chain drew one per run, a wider law)
        firsts = [r["act"][0] for v in result["critic_runs"]["styles"].values() for r in v["runs"]]
        assert len(firsts) == 3 and all(np.array_equal(f, result["critic_runs"]["start_act"]) for f in firsts)
        seeded = run["main"]([folder, "--runs", "1", "--critic_samples", "5", "--seed", "2"])
        assert seeded["out_dir"].endswith("_opt_seed2")  # another seed's analysis overwrote the default's folder
        for bad in (["--transient", "-1"], ["--critic_samples", "0"]):
            with pytest.raises(SystemExit):
                run["main"]([folder, "--runs", "1", *bad])
        names = ("styles.csv", "trajectories.png", "speeds.png", "return_distribution.png", "start_returns.csv")
    for name in names:
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    with pytest.raises(SystemExit, match="this analysis needs"):
        other = "analyze_crossroad.py" if script == "analyze_static_obstacle.py" else "analyze_static_obstacle.py"
        runpy.run_path(os.path.join(ROOT, "example_run", other))["main"]([folder, "--runs", "1"])
    fresh = runpy.run_path(os.path.join(ROOT, "example_run", "evaluate_vehicle_episodes.py"))["main"](
        [folder, "--episodes", "2", "--stochastic", "--out", str(tmp_path / "fresh.csv")])
    assert fresh["returns"].shape == (2,) and 0 <= fresh["collisions"] <= 2
    assert len((tmp_path / "fresh.csv").read_text().splitlines()) == 3
    # every saved network through the same episodes, one row each, and the best one that neither collided nor left
    # the road named (the training's best network can be one that collides)
    from gops_dsacd.utils.policy_runner import saved_iterations
    evaluate_all = runpy.run_path(os.path.join(ROOT, "example_run", "evaluate_vehicle_episodes.py"))["main"]
    every = evaluate_all([folder, "--episodes", "2", "--iteration", "all", "--out", str(tmp_path / "all.csv")])
    assert [r["iteration"] for r in every["rows"]] == saved_iterations(folder) and len(every["rows"]) >= 2
    for row in every["rows"]:  # each row is that network's own fresh evaluation
        one = evaluate_all([folder, "--episodes", "2", "--iteration", str(row["iteration"]),
                            "--out", str(tmp_path / "one.csv")])
        assert (one["mean_return"], one["collisions"], one["off_road"]) == (
            row["mean_return"], row["collisions"], row["off_road"])
    clean = [r for r in every["rows"] if r["collisions"] == 0 and r["off_road"] == 0 and r["stalled"] == 0]
    assert every["clean_best"] == (max(clean, key=lambda r: r["mean_return"]) if clean else None)
    lines = (tmp_path / "all.csv").read_text().splitlines()
    assert lines[0].startswith("iteration,mean_return,std_return,collisions,off_road,stalled,steady_lateral_error_cm,"
                               "evaluation_return") and len(lines) == len(every["rows"]) + 1
    with pytest.raises(SystemExit):  # argparse's error: no saved iteration's name
        evaluate_all([folder, "--iteration", "latest"])
    with pytest.raises(SystemExit):  # a missing --out folder, before the episodes (it failed after all of them)
        runpy.run_path(os.path.join(ROOT, "example_run", "evaluate_vehicle_episodes.py"))["main"](
            [folder, "--episodes", "1", "--out", str(tmp_path / "nodir" / "x.csv")])
    with pytest.raises(ValueError, match=r"--transient 10: the episodes last 4 s \(40 steps.*allowed: seconds from 0 "
                                         r"to below 4"):
        runpy.run_path(os.path.join(ROOT, "example_run", "evaluate_vehicle_episodes.py"))["main"](
            [folder, "--episodes", "1", "--transient", "10", "--out", str(tmp_path / "never.csv")])  # every error NaN
    if env_id == "veh_meeting_static_obstacle":  # --env_kwargs: other starts than the trained ones
        evaluate = runpy.run_path(os.path.join(ROOT, "example_run", "evaluate_vehicle_episodes.py"))["main"]
        assert all(abs(r["others"][0][1]) <= 0.3 for r in fresh["runs"])  # the trained offset range
        moved = evaluate([folder, "--episodes", "2", "--env_kwargs", "{obstacle_offset_range: [1.5, 1.5]}"])
        assert [r["others"][0][1] for r in moved["runs"]] == [1.5, 1.5]
        evaluate([folder, "--episodes", "1", "--env_kwargs", "{obstacle_offset_range: [-1.5, -1.5]}"])
        tagged = [f for f in os.listdir(folder) if "_deterministic_env" in f]
        assert len(tagged) == 2  # beside, not over, the CSV; and one file per override
        evaluate([folder, "--episodes", "1"])
        evaluate([folder, "--episodes", "1", "--seed", "70000"])  # it overwrote the default seed's file
        fresh_files = {f for f in os.listdir(folder) if f.startswith("fresh_") and "_env" not in f}
        assert len(fresh_files) == 2 and any(f.endswith("_deterministic_seed70000.csv") for f in fresh_files)
        with pytest.raises(SystemExit, match="obstacle_ofset_range"):  # a misspelt keyword, named
            evaluate([folder, "--episodes", "1", "--env_kwargs", "{obstacle_ofset_range: [0, 0]}"])
        with pytest.raises(SystemExit):  # argparse's error: not a mapping
            evaluate([folder, "--episodes", "1", "--env_kwargs", "[1, 2]"])
        # a mapping is updated key by key: the other weights stay the trained ones, not the env's current table
        over = runpy.run_path(os.path.join(ROOT, "example_run", "evaluate_vehicle_episodes.py"))["over_trained"]
        trained = {"reward_weights": {"speed": 0.04, "lateral": 0.5}, "v_ref": 8.0}
        assert over(trained, {"reward_weights": {"speed": 0.0}, "v_ref": 6.0}) == {
            "reward_weights": {"speed": 0.0, "lateral": 0.5}, "v_ref": 6.0}
        assert over(trained, {"v_ref": None}) == {"reward_weights": trained["reward_weights"]}  # null: the default
        # a refused merged mapping says it was merged; a run key in env_kwargs is named; the episode length
        with pytest.raises(SystemExit, match=r"reward_weights was merged entry by entry with the trained"):
            evaluate([folder, "--episodes", "1", "--env_kwargs", "{reward_weights: {speed: -1.0}}"])
        with pytest.raises(SystemExit, match=r"env_kwargs sets max_episode_steps: a key of create_env"):
            evaluate([folder, "--episodes", "1", "--env_kwargs", "{max_episode_steps: 20}"])
        capsys.readouterr()
        short = evaluate([folder, "--episodes", "1", "--max_episode_steps", "25", "--transient", "1",
                          "--env_kwargs", "{steer_max: 0.5}"])
        assert len(short["runs"][0]["rew"]) <= 25
        out = capsys.readouterr().out  # the policy's unit actions map onto the wider box: said
        assert "note: the action box is low [-0.5, " in out and "another controller, not the trained one" in out


def test_fresh_episodes_count_collisions_of_a_straight_policy_and_none_of_a_swerve():
    env = create_env(env_id="veh_meeting_static_obstacle")
    straight = analysis.fresh_episodes(env, analysis.scripted_swerve(env, 0), 3)
    swerve = analysis.fresh_episodes(env, analysis.scripted_swerve(env, 1), 3)
    assert straight["collisions"] == 3 and swerve["collisions"] == 0 and swerve["off_road"] == 0
    assert swerve["mean_return"] > straight["mean_return"] and straight["returns"].shape == (3,)
    assert [r["x"][0] for r in swerve["runs"]] == [r["x"][0] for r in analysis.fresh_episodes(
        env, analysis.scripted_swerve(env, 1), 3)["runs"]]  # same seeds, same starts


def test_fresh_episodes_steady_lateral_error_of_a_lane_keeper_and_of_a_drift():
    env = create_env(env_id="veh_meeting_crossroad")
    keeper = analysis.fresh_episodes(env, analysis.scripted_yield(env), 3)
    assert keeper["collisions"] == 0 and 0.0 <= keeper["steady_lateral_error_cm"] < 10.0
    run = {"dt": 0.1, "collision": False, "off_road": False,
           "lateral_offset": np.r_[np.full(30, 9.0), np.full(10, -0.2)]}
    assert analysis.steady_lateral_error(run, 3.0) == pytest.approx(0.2)  # the first 3 s are left out
    assert math.isnan(analysis.steady_lateral_error({**run, "collision": True}))
    assert math.isnan(analysis.steady_lateral_error({**run, "off_road": True}))  # its exit is no tracking error
    assert math.isnan(analysis.steady_lateral_error({**run, "stalled": True}))  # standing still drifts no further
    assert math.isnan(analysis.steady_lateral_error({**run, "lateral_offset": np.zeros(30)}))
    # the check and the window count steps alike: 3.96 s of 40 steps leaves the last step (rounding skipped all
    # 40 and gave NaN after the check had passed it), and 0.26 s starts the window at the step at 0.3 s
    run40 = {**run, "lateral_offset": np.r_[np.zeros(39), 0.5]}
    analysis.check_transient(create_env(env_id="veh_meeting_crossroad", max_episode_steps=40), 3.96)
    assert analysis.steady_lateral_error(run40, 3.96) == pytest.approx(0.5)
    assert analysis.transient_steps(0.26, 0.1) == 2 and analysis.transient_steps(0.3, 0.1) == 3
    with pytest.raises(ValueError, match="no step would be left"):
        analysis.check_transient(create_env(env_id="veh_meeting_crossroad", max_episode_steps=40), 4.0)
    static = create_env(env_id="veh_meeting_static_obstacle")
    straight = analysis.fresh_episodes(static, analysis.scripted_swerve(static, 0), 2)
    assert straight["collisions"] == 2 and math.isnan(straight["steady_lateral_error_cm"])  # every run collided


def test_the_crossroad_critic_law_is_the_lower_twins_and_repeats_for_a_seed():
    """It read q1 only and sampled from the global RNG, unlike plot_return_distribution at the same state."""
    import torch

    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet

    class Gaussian(torch.nn.Module):
        def __init__(self, mean):
            super().__init__()
            self.mean = mean

        def forward(self, obs, act):
            return torch.tensor([[self.mean, 1.0]])

    twins = type("N", (), {"q1": Gaussian(-2.0), "q2": Gaussian(-5.0)})()
    obs, act = np.zeros(len(OBS_NAMES), dtype=np.float32), np.zeros(2, dtype=np.float32)
    assert analysis.critic_return_distribution(twins, "ActionValueDistri", obs, act, 1.0)["mean"] == -5.0
    torch.manual_seed(0)
    dvns = type("N", (), {"q1": DiffusionValueNet(len(OBS_NAMES), 2, hidden_sizes=(8,), num_steps=3),
                          "q2": DiffusionValueNet(len(OBS_NAMES), 2, hidden_sizes=(8,), num_steps=3)})()
    before = torch.get_rng_state()
    one, two = (analysis.critic_return_distribution(dvns, "DiffusionValueNet", obs, act, 1.0, n=20, seed=3)
                for _ in range(2))
    assert np.array_equal(one["samples"], two["samples"]) and torch.equal(torch.get_rng_state(), before)

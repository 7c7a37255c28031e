"""Crossroads: how early the surrounding car's style shows (docs/environments.md).

For 200 seeds per style: whether the car starts inside `react_distance` of the conflict point, and whether the
change of its speed in the first step (the ego at zero action) tells the style with a +-0.15 m/s threshold.

    python benchmarks/crossroad_style_cue.py
"""
import numpy as np

from gops_dsacd.env.env_vehicle.veh_meeting_crossroad import STYLES, VehMeetingCrossroadEnv

env = VehMeetingCrossroadEnv()
inside, right, total, distances = 0, 0, 0, []
for style in STYLES:
    for seed in range(200):
        env.reset(seed=seed, options={"style": style})
        d, v0 = env.sur_to_conflict(), float(env.sur[3])
        distances.append(d)
        inside += d <= env.react_distance
        *_, info = env.step(np.zeros(2))
        change = info["sur_speed"] - v0  # m/s
        guess = "aggressive" if change > 0.15 else "conservative" if change < -0.15 else "normal"
        right += guess == style
        total += 1
print(f"start distance {min(distances):.1f} to {max(distances):.1f} m; inside react_distance {inside / total:.3f}; "
      f"style from the first speed change right {right / total:.3f} (of {total})")

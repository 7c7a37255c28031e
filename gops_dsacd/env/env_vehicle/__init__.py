"""Vehicle-meeting scenarios. Importing this package registers them with gymnasium (idempotent), so that
`gymnasium.make("gops_dsacd/VehMeetingStaticObstacle-v0")` works after `import gops_dsacd.env.env_vehicle`
(or in one go: `gymnasium.make("gops_dsacd.env.env_vehicle:gops_dsacd/VehMeetingCrossroad-v0")`)."""
import gymnasium

GYMNASIUM_IDS = {
    "gops_dsacd/VehMeetingStaticObstacle-v0":
        "gops_dsacd.env.env_vehicle.veh_meeting_static_obstacle:VehMeetingStaticObstacleEnv",
    "gops_dsacd/VehMeetingCrossroad-v0": "gops_dsacd.env.env_vehicle.veh_meeting_crossroad:VehMeetingCrossroadEnv",
}


def register_gymnasium_envs() -> None:
    """Register both ids (100 steps of 0.1 s); a second call does nothing."""
    for env_id, entry_point in GYMNASIUM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=100)


register_gymnasium_envs()

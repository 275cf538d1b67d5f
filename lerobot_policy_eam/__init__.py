import lerobot_eam  # noqa: F401  (importing registers the `eam` policy, the `eam_panda` env and the gym id)

"""vilc.gym: the Duplo insertion with uncertainty (:mod:`vilc.gym.task`) as a Gymnasium environment.

    import gymnasium as gym, vilc.gym
    env = gym.make("vilc/DuploInsert-v0")             # starts its own lockstep simulator
    env = gym.make("vilc/DuploInsert-v0", connect="tcp/127.0.0.1:7447")

Needs the ``rl`` extra (gymnasium; stable-baselines3 for ``vilc rl``).
"""

from gymnasium.envs.registration import register, registry

ENV_ID = "vilc/DuploInsert-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="vilc.gym.env:DuploInsertEnv", disable_env_checker=True)

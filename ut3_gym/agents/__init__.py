"""Schedulers: the policy base, registry and baselines (:mod:`~ut3_gym.agents.baselines`),
playing an episode (:mod:`~ut3_gym.agents.rollout`), and Stable-Baselines3 models
(:mod:`~ut3_gym.agents.sb3`)."""

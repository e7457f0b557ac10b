"""Stable-Baselines3: training a scheduler (:mod:`~ut3_gym.agents.sb3.train`) and loading a
model without running code from its file (:mod:`~ut3_gym.agents.sb3.load`)."""

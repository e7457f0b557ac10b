"""The environments: the λ protocol (:mod:`~ut3_gym.envs.lam`), its multi-objective view
(:mod:`~ut3_gym.envs.multi_objective`), the streaming protocol
(:mod:`~ut3_gym.envs.streaming`), and the registration of their ids
(:mod:`~ut3_gym.envs.registration`)."""

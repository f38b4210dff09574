"""
The rl-baselines3-zoo hyperparameters of CRAR (``crar.yml``), installed with the package as
``sb3_crar.zoo_configs`` so that a wheel ships them too (``sb3_crar.zoo.default_config()`` finds the file).
"""

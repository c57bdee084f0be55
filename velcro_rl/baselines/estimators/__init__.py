"""Boundary estimators behind tactile-greedy and vision-greedy: the networks, their labelled data, fitting.

- :mod:`~velcro_rl.baselines.estimators.tactile`: the recurrent estimator from touch and proprioception;
- :mod:`~velcro_rl.baselines.estimators.tactile_data`: exploration episodes labelled with the true boundary;
- :mod:`~velcro_rl.baselines.estimators.vision`: the RGB-D image estimator (needs torchvision);
- :mod:`~velcro_rl.baselines.estimators.vision_data`: camera frames of exploration episodes, labelled.

Both are fitted by ``python -m velcro_rl.baselines.train_estimator kind=tactile|vision``.
"""

# @package _global_
# Tactile-greedy (the paper's section V-D): GeomGreedy on the boundary estimated from touch by a trained
# LSTM (evaluation only: velcro-evaluate agent=tactile_greedy [checkpoint=<estimator.pt>]; default: the
# shipped pretrained/tactile_estimator.pt, made by python -m velcro_rl.baselines.train_estimator).
agent:
  name: tactile_greedy

# @package _global_
# Vision-greedy (the paper's section V-D): GeomGreedy on the boundary estimated from each RGB-D frame of the
# fixed camera by a trained ResNet-18 (evaluation only: velcro-evaluate agent=vision_greedy
# [checkpoint=<estimator.pt>]; default: the shipped pretrained/vision_estimator.pt, made by
# python -m velcro_rl.baselines.train_estimator kind=vision). Needs torchvision (the `vision` extra).
agent:
  name: vision_greedy

# @package _global_
# Ablation: tactile samples only (no gripper pose).
env:
  obs: no_position
agent:
  qnet:
    use_tactile: true
    use_position: false

# @package _global_
# Ablation: gripper pose only (no tactile input).
env:
  obs: no_force
agent:
  qnet:
    use_tactile: false
    use_position: true

# @package _global_
# Tactile samples and gripper pose.
env:
  obs: full
agent:
  qnet:
    use_tactile: true
    use_position: true

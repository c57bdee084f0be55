# @package _global_
# Scripted baseline with privileged geometry (evaluation only: velcro-evaluate agent=geom_greedy).
agent:
  name: geom_greedy

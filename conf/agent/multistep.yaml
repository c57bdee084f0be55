# @package _global_
# Multi-step DRQN (the paper's method): recurrent Q-network, up to env.tau primitives per decision
# (tau=8 by default; `tau=1|2|4|8` on the command line).
agent:
  name: multistep
  qnet:
    recurrent: true

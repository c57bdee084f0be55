# @package _global_
# Single-step DRQN (Hausknecht & Stone): recurrent Q-network, one primitive per decision.
# Always tau 1 (the top-level `tau` value is ignored).
agent:
  name: singlestep
  qnet:
    recurrent: true
env:
  tau: 1

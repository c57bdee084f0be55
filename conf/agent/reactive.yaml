# @package _global_
# Reactive DQN: no memory, the current observation only, one primitive per decision.
agent:
  name: reactive
  qnet:
    recurrent: false
env:
  tau: 1

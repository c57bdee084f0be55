# @package _global_
# The simulator's reward, the true count of hooks broken in each primitive (the default). The option
# is not called `true`: Hydra reads `reward=true` on the command line as a boolean and refuses it.
reward:
  source: simulator

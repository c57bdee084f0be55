# @package _global_
# Scripted baseline: one random upper-hemisphere direction kept to the end (evaluation only).
agent:
  name: open_loop

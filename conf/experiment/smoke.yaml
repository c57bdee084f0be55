# @package _global_
# A complete, tiny run: a few hundred decisions of training, one validation on 2 geometries and a
# checkpoint, in under 3 minutes on a 2-core machine (training itself is capped at 1.5 minutes).
#   python -m velcro_rl.train experiment=smoke [agent=singlestep|reactive] [logger=csv]
env:
  norm_steps: 20
train:
  total_frames: 200
  max_minutes: 1.5
  frames_per_batch: 20
  learning_starts: 40
  updates_per_batch: 2
replay:
  capacity: 2000
  batch_size: 16
eval:
  every_frames: 0
  episodes: 2
checkpoint:
  every_frames: 100
  every_minutes: null

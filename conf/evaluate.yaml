# velcro-rl evaluation application: `python -m velcro_rl.evaluate checkpoint=<run dir> case=1 episodes=100`
# or a scripted baseline: `python -m velcro_rl.evaluate agent=open_loop case=1 episodes=100`.
defaults:
  - evaluate_schema
  - env: case1
  - agent: null
  - _self_

hydra:
  run:
    dir: outputs/eval/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/eval/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_case${case}
  job:
    chdir: false

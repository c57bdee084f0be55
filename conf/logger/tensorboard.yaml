# TensorBoard event files under <run_dir>/logs/<exp_name>.
backend: tensorboard

# TorchRL's Ray collector: num_collectors remote env workers on a Ray cluster feed this training loop.
#   pip install 'velcro-rl[ray]'
#   python -m velcro_rl.train collector=ray collector.num_collectors=4                 # a local cluster
#   python -m velcro_rl.train collector=ray collector.ray_address=auto                 # an existing one
backend: ray
num_collectors: 2
ray_address: null
ray_num_cpus: null
ray_memory_gb: 1.0

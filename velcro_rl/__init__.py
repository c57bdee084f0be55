"""velcro-rl."""

from velcro_rl._gl_order import load_triton_first as _load_triton_first

_load_triton_first()  # before dm_control loads Mesa's libEGL (see velcro_rl/_gl_order.py)

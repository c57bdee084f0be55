"""Synthetic replay slices for the learner benchmarks (``symmetry_cost.py``, ``learner_update.py``)."""

from __future__ import annotations

import torch
from tensordict import TensorDict

SAMPLES_PER_PRIMITIVE = 15
"""Tactile samples per primitive (``envs/spec.py``: 30 Hz over 0.5 s)."""


def synthetic_slices(net, lead: tuple, tau: int = 8, primitives: torch.Tensor | None = None,
                     seed: int = 1) -> TensorDict:
    """Random observations shaped like the replay's slices (``lead = (batch, slice_len)``) or one step (``()``).

    The tactile history of a decision holds ``15 k`` valid samples of ``15 tau``, in front, as
    ``MacroActionTransform`` writes them, for ``k = primitives`` (``lead``-shaped; default 1 everywhere)
    primitives; the next observation gets the same ``k``.
    """
    g = torch.Generator().manual_seed(seed)
    length = tau * SAMPLES_PER_PRIMITIVE
    k = torch.ones(lead, dtype=torch.long) if primitives is None else primitives.reshape(lead)
    mask = torch.arange(length) < (SAMPLES_PER_PRIMITIVE * k).unsqueeze(-1)
    state_shape = tuple(net.make_primer().primers["recurrent_state_h"].shape)
    td = TensorDict(
        {
            "tactile": torch.randn(*lead, length, 12, generator=g) * mask.unsqueeze(-1),
            "tactile_mask": mask,
            "position": torch.randn(*lead, 6, generator=g),
            "is_init": torch.zeros(*lead, 1, dtype=torch.bool),
            "recurrent_state_h": torch.zeros(*lead, *state_shape),
            "recurrent_state_c": torch.zeros(*lead, *state_shape),
        },
        batch_size=list(lead),
    )
    if len(lead) == 2:
        td["is_init"][:, 0] = True
        actions = torch.randint(0, 6, lead, generator=g)
        td["action"] = torch.nn.functional.one_hot(actions, 6)
        nxt = td.select("tactile", "tactile_mask", "position").clone()
        nxt["tactile"] = torch.randn(*lead, length, 12, generator=g) * mask.unsqueeze(-1)
        nxt["reward"] = torch.rand(*lead, 1, generator=g)
        nxt["done"] = torch.zeros(*lead, 1, dtype=torch.bool)
        nxt["terminated"] = torch.zeros(*lead, 1, dtype=torch.bool)
        nxt["truncated"] = torch.zeros(*lead, 1, dtype=torch.bool)
        nxt["macro_steps"] = k.unsqueeze(-1).clone()
        td["next"] = nxt
        td["valid"] = torch.ones(*lead, 1, dtype=torch.bool)
    return td

"""The published numbers of Yuan, Häni and Isler (ICRA 2021), Tables I and II, for comparison.

Each Table I row: ``(eta, t_f, G)`` per test case (success rate in [0, 1], mean finish time in
actions, mean return in hooks). Row keys are the methods as :func:`method_key` names them.
"""

from __future__ import annotations

TABLE1: dict[str, dict[int, tuple[float, float, float]]] = {
    "geom_greedy": {1: (1.00, 49.5, 216), 2: (1.00, 52.7, 216), 3: (1.00, 61.8, 216)},
    "open_loop": {1: (0.36, 144, 79), 2: (0.21, 160, 51), 3: (0.10, 173, 29)},
    "vision_greedy": {1: (1.00, 62, 216), 2: (0.77, 115, 174), 3: (0.59, 164, 152)},
    "tactile_greedy": {1: (0.59, 146, 139), 2: (0.22, 174, 84), 3: (0.15, 186, 54)},
    "reactive/full": {1: (0.62, 157, 146), 2: (0.44, 171, 118), 3: (0.22, 183, 73)},
    "singlestep/no_position": {1: (0.56, 158, 127), 2: (0.39, 173, 91), 3: (0.26, 165, 75)},
    "singlestep/no_force": {1: (0.60, 171, 145), 2: (0.57, 154, 147), 3: (0.41, 170, 103)},
    "singlestep/full": {1: (0.82, 139, 184), 2: (0.68, 143, 155), 3: (0.47, 152, 122)},
    "multistep/no_position": {1: (0.68, 142, 167), 2: (0.65, 149, 153), 3: (0.56, 177, 148)},
    "multistep/no_force": {1: (0.75, 146, 174), 2: (0.70, 151, 172), 3: (0.52, 182, 136)},
    "multistep/full": {1: (0.98, 82, 213), 2: (0.92, 97, 206), 3: (0.85, 129, 191)},
}
"""Table I of the paper: method -> case -> (eta, t_f, G)."""

TABLE2: dict[int, dict[int, float]] = {
    1: {1: 0.82, 2: 0.68, 3: 0.47},
    2: {1: 0.84, 2: 0.65, 3: 0.61},
    4: {1: 0.97, 2: 0.88, 3: 0.76},
    8: {1: 0.98, 2: 0.92, 3: 0.85},
}
"""Table II of the paper: tau -> case -> success rate of the multi-step DRQN."""

METHOD_NAMES: dict[str, str] = {
    "geom_greedy": "Geom-greedy (full obs.)",
    "open_loop": "Open loop",
    "vision_greedy": "Vision-greedy",
    "tactile_greedy": "Tactile-greedy",
    "reactive/full": "Reactive",
    "singlestep/no_position": "Single-step DRQN w/o pos.",
    "singlestep/no_force": "Single-step DRQN w/o force",
    "singlestep/full": "Single-step DRQN",
    "multistep/no_position": "Multi-step DRQN w/o pos.",
    "multistep/no_force": "Multi-step DRQN w/o force",
    "multistep/full": "Multi-step DRQN",
}
"""Row labels in the paper's order."""


def method_key(agent: str, obs: str | None = None) -> str:
    """``"multistep/no_force"`` for a learned agent, the agent's name for a scripted baseline."""
    return agent if obs is None else f"{agent}/{obs}"


def method_name(key: str) -> str:
    """The paper's label of a method key (the key itself for a method the paper did not have)."""
    return METHOD_NAMES.get(key, key)

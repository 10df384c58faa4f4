"""
The layout of a fleet of actors on one DDS domain, ROS-free (online_learning.launch.py actors:=N).

Actor ``i`` of ``n`` is a sim_bridge + policy_node pair in namespace ``actor_<i>`` (a single
actor stays at the root, as before fleets): its observation, action, clock and metadata topics
are its own. What the whole fleet shares with the one trainer_node and recorder is remapped to
the absolute names: each simulator's ``transition``, ``episode`` and ``environment`` records go to
``/transition``, ``/episode`` and ``/environment`` and it paces itself by ``/learner_progress``;
each policy node takes ``/checkpoint`` (and ``/environment``, for its pairing check). The records
carry the actor's name (sim_bridge's ``actor``, by default its namespace), so the learner pays
each simulator its own tag (``sspg_ros.data.pacing``) and readers keep each actor's episodes
apart. docs/nodes.md, "A fleet of actors".
"""

from __future__ import annotations

from sspg_ros.errors import UsageError

SIM_SHARED = ('transition', 'episode', 'environment', 'learner_progress')
POLICY_SHARED = ('checkpoint', 'environment')


def namespace(i: int, n: int) -> str:
    """Return actor ``i``'s namespace in a fleet of ``n`` ('' for a single actor)."""
    if not 0 <= i < n:
        raise UsageError(f'actor {i} of a fleet of {n}: actors are numbered 0 to {n - 1}')
    return f'actor_{i}' if n > 1 else ''


def remappings(role: str, i: int, n: int) -> list[tuple[str, str]]:
    """Return the (from, to) remappings of actor ``i``'s ``role`` ('sim' or 'policy')."""
    names = {'sim': SIM_SHARED, 'policy': POLICY_SHARED}[role]
    return [(t, f'/{t}') for t in names] if namespace(i, n) else []


def ros_args(role: str, i: int, n: int) -> list[str]:
    """Return the ``--ros-args`` that put actor ``i``'s ``role`` node in its place (no launch)."""
    ns = namespace(i, n)
    out = ['-r', f'__ns:=/{ns}'] if ns else []
    for a, b in remappings(role, i, n):
        out += ['-r', f'{a}:={b}']
    return out

"""PyBullet client lifecycle and tiny world helpers, so that nothing above the world layer calls
pybullet itself."""

from __future__ import annotations

import pybullet as p


def connect_direct() -> int:
    """A new headless (DIRECT) PyBullet client id."""
    cid = p.connect(p.DIRECT)
    if cid < 0:
        raise RuntimeError("could not open a PyBullet DIRECT client")
    return cid


def disconnect(client_id: int) -> None:
    """Close a client (no error if it is already closed)."""
    try:
        p.disconnect(physicsClientId=client_id)
    except p.error:
        pass


def add_box_obstacle(client_id: int, half_extents, position) -> int:
    """A static collision box (no visual) at ``position``; returns its body id."""
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=client_id)
    return p.createMultiBody(0, col, basePosition=list(position), physicsClientId=client_id)

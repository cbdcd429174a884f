"""PyBullet client lifecycle and tiny world helpers, so that nothing above the world layer calls
pybullet itself."""

from __future__ import annotations

import pybullet as p


#: getCameraImage calls made in each open client through :func:`camera_image` (TinyRenderer's
#: output can depend on the parity of that count: see :mod:`twin.world.renderer`).
_CAMERA_CALLS: dict[int, int] = {}


def connect_direct() -> int:
    """A new headless (DIRECT) PyBullet client id (its camera call count starts at 0)."""
    cid = p.connect(p.DIRECT)
    if cid < 0:
        raise RuntimeError("could not open a PyBullet DIRECT client")
    _CAMERA_CALLS[cid] = 0
    return cid


def disconnect(client_id: int) -> None:
    """Close a client (no error if it is already closed)."""
    from twin.world.meshes import forget

    _CAMERA_CALLS.pop(client_id, None)
    forget(client_id)
    try:
        p.disconnect(physicsClientId=client_id)
    except p.error:
        pass


def camera_calls(client_id: int) -> int:
    """How many getCameraImage calls :func:`camera_image` made in this client since it was opened
    by :func:`connect_direct` (or since the first call, for a client opened otherwise)."""
    return _CAMERA_CALLS.get(client_id, 0)


def camera_image(client_id: int, width: int, height: int, view: list, proj: list, light_kwargs: dict,
                 segmentation: bool = False):
    """One TinyRenderer ``getCameraImage`` call, counted per client; with ``segmentation`` the fifth
    output is the per-pixel body unique id (-1 where nothing is drawn), else nothing."""
    _CAMERA_CALLS[client_id] = _CAMERA_CALLS.get(client_id, 0) + 1
    return p.getCameraImage(width, height, viewMatrix=view, projectionMatrix=proj, renderer=p.ER_TINY_RENDERER,
                            flags=0 if segmentation else p.ER_NO_SEGMENTATION_MASK, physicsClientId=client_id,
                            **light_kwargs)


def add_box_obstacle(client_id: int, half_extents, position) -> int:
    """A static collision box (no visual) at ``position``; returns its body id."""
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=client_id)
    return p.createMultiBody(0, col, basePosition=list(position), physicsClientId=client_id)

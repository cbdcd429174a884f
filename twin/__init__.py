"""Digital twin for dual-hemispherical photometric visual servoing (DHPVS).

Floors (imports flow downwards only):
    core   : camera, calib, geometry, photometric, control, analytic  (no PyBullet)
    world  : twin.world.*  (PyBullet client, robot, scenes, renderer)
    plants : twin.plants, twin.safety
    loop   : twin.servo
    sinks  : twin.sinks
    apps   : twin.apps.*
    cli    : twin.cli
"""

__version__ = "0.1.0"

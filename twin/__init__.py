"""Digital twin for dual-hemispherical photometric visual servoing (DHPVS).

The package is built in floors; a module imports only from its own floor or the floors below
(``tests/test_layers.py`` walks every import and fails on an upward one or on a circle):

    base   geometry, camera, timing, validate, yamlio, fmt, records, rundir,   (numpy, scipy, OpenCV, YAML)
           resources, threads
    core   calib, photometric, control, realism, metrics, analytic, methods   (no PyBullet)
    world  twin.world.*: the PyBullet client, scenes, robot, renderers
    plants plants, safety                                                     (no PyBullet)
    loop   servo
    spec   runfile, campaignfile, uncertainty, calibration: run and campaign files -> typed specs; unknowns, their
           samples and their calibration against real outcomes
    cell   cell: a run's world, plant, sensor and desired acquisition
    sinks  twin.sinks.*, campaign_store
    apps   twin.apps.*: replay, servo, campaign, table, analyze, bench, snapshot, plan-desired, ensemble
    api    api: the Python API (stable names for scripts and notebooks)
    envs   twin.envs.*: Gymnasium environments (a cell as an RL environment)
    cli    cli
"""

__version__ = "0.1.0"

#: The floors, lowest first: (name, module prefixes). A module's floor is that of its longest prefix.
LAYERS = (
    ("base", ("twin.geometry", "twin.camera", "twin.timing", "twin.validate", "twin.yamlio", "twin.fmt",
              "twin.records", "twin.rundir", "twin.resources", "twin.threads")),
    ("core", ("twin.calib", "twin.photometric", "twin.control", "twin.realism", "twin.metrics", "twin.analytic",
              "twin.methods")),
    ("world", ("twin.world",)),
    ("plants", ("twin.plants", "twin.safety")),
    ("loop", ("twin.servo",)),
    ("spec", ("twin.runfile", "twin.campaignfile", "twin.uncertainty", "twin.calibration")),
    ("cell", ("twin.cell",)),
    ("sinks", ("twin.sinks", "twin.campaign_store")),
    ("apps", ("twin.apps",)),
    ("api", ("twin.api",)),
    ("envs", ("twin.envs",)),
    ("cli", ("twin.cli",)),
)

"""Dual-hemispherical photometric servoing as a Gymnasium environment: ``twin/DualFisheyeServo-v0``.

A policy sees both lenses' grey images and sends the rig twist; the twin moves the rig for one
camera frame (1/30 s) and renders the next acquisition.

* **Observation** (``Dict``): ``current``, the two lenses (c1, c2) as uint8, shape (2, W, W); and,
  unless ``include_desired=False``, ``desired``, the desired acquisition, same shape.
* **Action** (``Box``, float32, shape (6,)): the rig twist ``v_rig = (vx, vy, vz, wx, wy, wz)``
  in the rig frame, m/s and rad/s, within +-``max_linear_mps`` and +-``max_angular_rps``
  (default 1 and 1: 3.3 cm and 1.9 deg per frame). An action outside the box is scaled down as a
  whole until it fits, so its direction is kept.
* **Reward**: ``-cost / cost_0`` after the step, where cost = ||s - s*||^2 as DHPVS sees it (the
  run's feature settings; the loop's ``cost``) and cost_0 its value at the reset (-1 at the start,
  0 at the desired image); plus ``success_bonus`` when the step ends within the paper's CS
  criterion (< 1 cm and < 1 deg of the desired pose), minus ``violation_penalty`` when it ends in
  a limit violation (a free rig: leaving the cell box -- the house's shell, the analytic room's
  walls less the lens reach -- or its camera body meeting an obstacle, as in the campaign; the
  arm: joint, workspace, self-collision and collision limits).
* **terminated** on the CS criterion or a violation; **truncated** after ``max_steps`` steps (the
  run's ``loop.max_iterations``: 300 for the campaign).
* **info**: ``pose_error`` ({t_mm, r_deg, t_norm_mm, r_norm_deg}: the rig in the desired rig
  frame), ``violation`` (the record as a dict, or None), ``cond`` (cond(L) of DHPVS at this
  acquisition), ``cost``, ``is_success``, ``step``, ``twist`` (what was applied).

**Reset**: from a campaign (default ``runs/sim/table1.yaml``: the house, a free rig), one desired
pose and one displacement of the named difficulty (d1 +-[0, 0.33] m^3, +-[0, 7.5] deg^3; d2
[0.33, 0.66] / [7.5, 15]; d3 [0.66, 1.0] / [15, 22.5]) drawn by the campaign's own sampler
(:func:`twin.apps.campaign.sample_poses`: clearances, heights, yaw, straight-path clearance) from a
seed drawn from the environment's generator; or, with ``run``, the run file's start every time.
The episode's seed also seeds the sensor noise: ``reset(seed=k)`` gives the same episode bit for bit.
The world is built once (``__init__``, about 1 s for the house); a reset re-renders the desired and
the start acquisitions in it (:meth:`twin.cell.Cell.reset`). ``options`` of ``reset``:
``difficulty`` (another one for this episode), or ``desired_pose`` and/or ``displacement`` (six
numbers each, t_m then thetau_deg; a free rig only) to set the episode by hand.
"""

from __future__ import annotations

import dataclasses

import gymnasium
import numpy as np
from gymnasium import spaces

from twin import methods
from twin.metrics import converged
from twin.records import PoseError

#: Default bounds of the action: (m/s, rad/s) on each linear and angular component.
ACTION_BOUNDS = (1.0, 1.0)


def fit_twist(action, high) -> np.ndarray:
    """``action`` scaled by one factor in (0, 1] so that every component lies within +-``high``."""
    a = np.asarray(action, dtype=np.float64).reshape(6)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action: expected six finite numbers, got {a.tolist()}")
    over = np.abs(a) / np.asarray(high, np.float64)
    k = 1.0 / over.max() if over.max() > 1.0 else 1.0
    return a * k


def _u8(images) -> np.ndarray:
    return np.stack([np.clip(np.rint(np.asarray(i, np.float32)), 0, 255).astype(np.uint8) for i in images])


class DualFisheyeServoEnv(gymnasium.Env):
    """The twin's servo task for reinforcement learning and for testing control laws as policies
    (module docstring: spaces, reward, termination, reset).

    Args:
        difficulty: campaign mode: the difficulty of the displacements ('d1', 'd2', 'd3' in
            table1.yaml).
        run: a run file (path, mapping or RunSpec): every episode starts from its start (arm or
            free rig); ``difficulty`` and ``campaign`` are then unused.
        campaign: the campaign whose scene, pose sampling, difficulties and run settings are used
            (path, mapping or CampaignSpec; default ``runs/sim/table1.yaml``).
        scene: another scene for the campaign's sampling (e.g. 'analytic': a fast numpy room).
        width: px per lens (the intrinsics scale exactly); None keeps the run's.
        renderer: 'tiny' or 'gl'.
        include_desired: put the desired acquisition in the observation.
        max_steps: steps before truncation (default: the run's loop.max_iterations).
        max_linear_mps, max_angular_rps: the action's bounds.
        success_bonus, violation_penalty: the terminal reward terms.
        render_mode: None or 'rgb_array' (current c1 | c2 above desired c1 | c2).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, difficulty: str | None = "d1", *, run=None, campaign=None, scene: str | None = None,
                 width: int | None = 64, renderer: str = "tiny", include_desired: bool = True,
                 max_steps: int | None = None, max_linear_mps: float = ACTION_BOUNDS[0],
                 max_angular_rps: float = ACTION_BOUNDS[1], success_bonus: float = 10.0,
                 violation_penalty: float = 10.0, render_mode: str | None = None):
        from twin.api import load_campaign, load_run
        from twin.cell import open_cell

        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        if not (max_linear_mps > 0 and max_angular_rps > 0):
            raise ValueError("max_linear_mps and max_angular_rps must be positive")
        self.render_mode = render_mode
        self.include_desired = bool(include_desired)
        self.success_bonus, self.violation_penalty = float(success_bonus), float(violation_penalty)
        changes = {"render.renderer": renderer}
        if width is not None:
            changes["camera.width"] = int(width)
        self.campaign, self._space, self.cell = None, None, None
        if run is not None:
            spec = load_run(run).with_fields(changes)
            self.difficulty = None
        else:
            from twin.campaignfile import run_spec
            from twin.runfile import runs_dir

            camp = load_campaign(campaign if campaign is not None else runs_dir() / "sim" / "table1.yaml")
            if scene is not None:
                camp = dataclasses.replace(camp, scene=scene)
            self._difficulties = {d.name: d for d in camp.difficulties}
            if difficulty not in self._difficulties:
                raise ValueError(f"difficulty: expected one of {', '.join(self._difficulties)}, got {difficulty!r}")
            self.campaign, self.difficulty = camp, difficulty
            spec = run_spec(camp, (0.0,) * 6, (0.0,) * 6, "env").with_fields(changes)
            spec = spec.replace(plant=dataclasses.replace(spec.plant, desired_pose=None))  # the scene's default pose
        self.max_steps = int(max_steps) if max_steps is not None else spec.loop.max_iterations
        if self.max_steps < 1:
            raise ValueError(f"max_steps: expected a positive number of steps, got {max_steps!r}")
        self.cell = open_cell(spec)
        if self.campaign is not None:
            from twin.apps.campaign import free_space

            self._space = free_space(self.campaign, scene=self.cell.scene,
                                     rig_collision=getattr(self.cell.plant, "collision", None))
        cams = self.cell.rig.cameras
        shape = (2, cams[0].height, cams[0].width)
        image = spaces.Box(0, 255, shape, np.uint8)
        self.observation_space = spaces.Dict({"current": image, **({"desired": image} if self.include_desired else {})})
        self._high = np.array([max_linear_mps] * 3 + [max_angular_rps] * 3, np.float64)
        self.action_space = spaces.Box(-self._high.astype(np.float32), self._high.astype(np.float32), (6,), np.float32)
        self._servo, self._cost0, self._t, self._acq = None, 1.0, 0, None

    # -- the cell ---------------------------------------------------------------------------------

    @property
    def run_spec(self):
        """The current episode's RunSpec (desired pose, displacement and seed included)."""
        return self.cell.spec

    @property
    def rig(self):
        """The calibrated rig (cameras, T_flange_camera), for policies that use the camera model."""
        return self.cell.rig

    def _measure(self, acq) -> tuple[float, float]:
        """(cost, cond(L)) of DHPVS at an acquisition, as the servo loop records them (the robot's
        own pixels left out), without solving for a twist."""
        exclude = [a.robot_mask for a in acq]
        return self._servo.measure([a.image for a in acq],
                                   exclude=exclude if any(m is not None for m in exclude) else None)

    def _obs(self) -> dict:
        obs = {"current": _u8([a.image for a in self._acq])}
        if self.include_desired:
            obs["desired"] = _u8(self.cell.desired_images)
        return obs

    def _info(self, cost, cond, violation, success, twist, err=None) -> dict:
        if err is None:
            err = PoseError.between(self.cell.plant.rig_pose(), self.cell.T_world_desired)
        return {"pose_error": err.to_dict(), "violation": None if violation is None else violation.to_dict(),
                "cond": cond, "cost": cost, "is_success": bool(success), "step": self._t,
                "twist": np.array(twist, dtype=np.float64)}

    # -- Gymnasium --------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        episode_seed = int(self.np_random.integers(0, 2**63 - 1))
        cell = self.cell
        if "desired_pose" in options or "displacement" in options:
            cell.reset(desired_pose=options.get("desired_pose"), displacement=options.get("displacement"),
                       seed=episode_seed)
        elif self.campaign is None:
            cell.reset(seed=episode_seed)
        else:
            from twin.apps.campaign import sample_poses

            name = options.get("difficulty", self.difficulty)
            if name not in self._difficulties:
                raise ValueError(f"options['difficulty']: expected one of {', '.join(self._difficulties)}, got {name!r}")
            one = dataclasses.replace(self.campaign, n_poses=1, seed=episode_seed,
                                      difficulties=(self._difficulties[name],))
            ((desired, (displacement,)),) = sample_poses(one, self._space)
            cell.reset(desired_pose=desired, displacement=displacement, seed=episode_seed)
        spec = cell.spec
        self._servo = methods.get("dhpvs").build(cell.rig.cameras, cell.rig.T_flange_camera, cell.desired_images,
                                                 spec.feature, spec.control)
        self._t = 0
        self._acq = cell.acquire(0)
        cost, cond = self._measure(self._acq)
        self._cost0 = cost if cost > 0 else 1.0
        return self._obs(), self._info(cost, cond, None, False, np.zeros(6))

    def step(self, action):
        if self._acq is None:
            raise RuntimeError("step() before reset()")
        v = fit_twist(action, self._high)
        res = self.cell.step(v, iteration=self._t)
        self._t += 1
        self._acq = self.cell.acquire(self._t)
        cost, cond = self._measure(self._acq)
        violation = getattr(res, "violation", None)
        err = PoseError.between(self.cell.plant.rig_pose(), self.cell.T_world_desired)
        success = violation is None and converged(err)
        reward = -cost / self._cost0 + (self.success_bonus if success else 0.0)
        if violation is not None:
            reward -= self.violation_penalty
        terminated = bool(success or violation is not None)
        truncated = bool(not terminated and self._t >= self.max_steps)
        return self._obs(), float(reward), terminated, truncated, self._info(cost, cond, violation, success, v, err)

    def render(self):
        if self.render_mode != "rgb_array" or self._acq is None or self.cell is None:
            return None
        cur = _u8([a.image for a in self._acq])
        des = _u8(self.cell.desired_images)
        grey = np.vstack([np.hstack(list(cur)), np.hstack(list(des))])
        return np.repeat(grey[:, :, None], 3, axis=2)

    def close(self):
        if self.cell is not None:
            self.cell.close()
            self.cell = None
        super().close()

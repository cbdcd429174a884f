# Real experiment #3: an even larger displacement, mostly rotation (paper Sec. V).
# Displacement: the start rig frame expressed in the desired rig frame, t in m and theta*u in deg
# (T_world_start = T_world_desired @ exp(displacement)); the paper's Delta r_i.
experiment: exp3
title: "Real experiment #3: an even larger displacement, mostly rotation"
scene: {name: lab, seed: 0}
plant:
  kind: arm            # the Doosan A0509 in PyBullet
  mode: physics        # velocity motors at 240 Hz, the arm lags as a real one does
  # q* (deg): chosen by `twin plan-desired runs/real/exp3.yaml` (seed 0, 300 samples): the desired and start
  # poses, the straight path between them and a tube of +-0.25 m / +-15 deg around it are inside every limit
  # (DHPVS paths that converge leave the straight line by 0.16-0.24 m); the paper does not give q*.
  desired_joints_deg: [-59.2, 10.5, 83.8, 0.0, 85.8, 301.8]
displacement: {t_m: [0.395, -0.221, 0.253], thetau_deg: [11.6, -31.0, -14.9]}
methods: [dhpvs, hpvs-c1, hpvs-c2]
camera: {width: 160}   # px per lens; intrinsics scaled exactly from calib/insta360_one_x2.yaml
feature: {blur_sigma_px: 1.0, rho_m: 1.0}   # paper: rho = 1 m for every pixel
control: {law: gn, gain: 15.0, L_at: current}   # v = -lambda L+ e (eq. 10), lambda in 1/s
sensor: {preset: realistic}   # the real cell's camera (README, sensor presets); `twin replay --preset ideal` for an ideal one
loop: {max_iterations: 600, frame_period_s: 0.0333333333}   # the ONE X2's 30 Hz
paper:    # what the paper reports for this experiment, for comparison
  dhpvs:
    outcome: converged
    final_error:
      t_mm: [0.3, -1.9, 0.1]
      r_deg: [-0.0, 0.0, 0.0]
  hpvs-c1: {outcome: violation, note: arm retracted into a self-collision posture}
  hpvs-c2: {outcome: violation, note: broad trajectory reached the limits of the workspace}
cell: cell.yaml   # the real cell's shared unknowns (camera, sensor, the arm's look): one draw per sample for every experiment
uncertain:   # what the paper does not give; `twin replay 3 --ensemble K` samples it (docs/ensembles.md)
  # Sensor-noise realisation: a nuisance, one seed per sample.
  seed: seed
  # Surface detail of the scene: texture_scale (metres per texture cycle, x tile_m) and texture_detail
  # (0 today's low-frequency spectra, 1 texture version 1's natural-image spectra) span both texture versions
  # the scenes have had (today: 4 and 0; version 1: 1 and 1; docs/results.md, "Scene content"). Detail takes
  # 3 levels and the texture seed 4 values so that the texture cache serves repeated samples (a new texture
  # set costs ~10 s to generate); texture_scale only tiles, any value costs nothing.
  scene.params.texture_scale: {uniform: [1.0, 4.0]}
  scene.params.texture_detail: {choice: [0.0, 0.5, 1.0]}
  scene.seed: {choice: [0, 1, 2, 3]}
  # q*: the paper does not give the arm configuration. The 5 best feasible ones of
  # `twin plan-desired runs/real/exp3.yaml --samples 300 --seed 0 --top 5` (the first is plant.desired_joints_deg).
  plant.desired_joints_deg:
    choice:
      - [-59.2, 10.5, 83.8, 0.0, 85.8, 301.8]
      - [34.1, 0.2, 97.3, 0.0, 82.4, 124.1]
      - [-45.7, -4.9, 88.6, 0.0, 96.4, 94.3]
      - [75.9, 22.1, 71.9, 0.0, 86.0, 97.1]
      - [-73.7, 1.8, 97.1, 0.0, 81.1, 271.6]

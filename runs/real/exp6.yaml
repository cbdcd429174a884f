# Real experiment #6: specular and transparent hall, depth 1-20 m, lights switched off and on twice (paper Sec. V).
# Displacement: the start rig frame expressed in the desired rig frame, t in m and theta*u in deg
# (T_world_start = T_world_desired @ exp(displacement)); the paper's Delta r_i.
experiment: exp6
title: "Real experiment #6: specular and transparent hall, depth 1-20 m, lights switched off and on twice"
scene: {name: hall, seed: 0}
plant:
  kind: arm            # the Doosan A0509 in PyBullet
  mode: physics        # velocity motors at 240 Hz, the arm lags as a real one does
  # q* (deg): chosen by `twin plan-desired runs/real/exp6.yaml` (seed 0, 300 samples): the desired and start
  # poses, the straight path between them and a tube of +-0.25 m / +-15 deg around it are inside every limit
  # (DHPVS paths that converge leave the straight line by 0.16-0.24 m); the paper does not give q*.
  desired_joints_deg: [71.8, 21.5, 88.9, 0.0, 69.7, 228.6]
displacement: {t_m: [0.137, 0.208, -0.215], thetau_deg: [50.8, 38.7, -7.9]}
methods: [dhpvs, hpvs-c1, hpvs-c2]
camera: {width: 160}   # px per lens; intrinsics scaled exactly from calib/insta360_one_x2.yaml
feature: {blur_sigma_px: 1.0, rho_m: 1.0}   # paper: rho = 1 m for every pixel
control: {law: gn, gain: 15.0, L_at: current}   # v = -lambda L+ e (eq. 10), lambda in 1/s
sensor: {preset: realistic}   # the real cell's camera (README, sensor presets); `twin replay --preset ideal` for an ideal one
loop: {max_iterations: 600, frame_period_s: 0.0333333333}   # the ONE X2's 30 Hz
events:   # ceiling lights switched off and on twice (paper: around iterations 120 and 260)
  - {iteration: 110, lights: 'off'}
  - {iteration: 130, lights: 'on'}
  - {iteration: 250, lights: 'off'}
  - {iteration: 270, lights: 'on'}
paper:    # what the paper reports for this experiment, for comparison
  dhpvs:
    outcome: converged
    final_error:
      t_mm: [0.1, -1.3, -0.1]
      r_deg: [0.0, 0.0, 0.0]
    # the lights' switching shows on the real error curve (Fig. 9e) "around iterations 120 and 260": the real
    # run was still going past ~260 iterations (a clue read off a figure: twin calibrate scores it softly)
    min_iterations: 260
cell: cell.yaml   # the real cell's shared unknowns (camera, sensor, the arm's look): one draw per sample for every experiment
uncertain:   # what the paper does not give; `twin replay 6 --ensemble K` samples it (docs/ensembles.md)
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
  # `twin plan-desired runs/real/exp6.yaml --samples 300 --seed 0 --top 5` (the first is plant.desired_joints_deg).
  plant.desired_joints_deg:
    choice:
      - [71.8, 21.5, 88.9, 0.0, 69.7, 228.6]
      - [7.5, 17.4, 92.7, 0.0, 69.8, 237.0]
      - [50.0, 6.2, 102.9, 0.0, 70.9, 219.8]
      - [-49.9, 11.6, 89.3, 0.0, 79.1, 232.1]
      - [83.2, 28.0, 80.0, 0.0, 72.0, 235.3]
  # The ceiling lights: the paper sees them go off and on "around iterations 120 and 260" in its error
  # curve, not how long each lasted. Off at 100-125 and 235-260, back on at 130-160 and 265-295: off for
  # 5-60 iterations (the twin's schedule above: 110-130, 250-270); the ranges do not overlap, so every
  # sample switches off before on.
  events.0.iteration: {integer: [100, 125]}
  events.1.iteration: {integer: [130, 160]}
  events.2.iteration: {integer: [235, 260]}
  events.3.iteration: {integer: [265, 295]}

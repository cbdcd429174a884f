# Real experiment #5: four people moving around the robot (dynamic occlusions) (paper Sec. V).
# Displacement: the start rig frame expressed in the desired rig frame, t in m and theta*u in deg
# (T_world_start = T_world_desired @ exp(displacement)); the paper's Delta r_i.
experiment: exp5
title: "Real experiment #5: four people moving around the robot (dynamic occlusions)"
scene: {name: lab_people, seed: 0}
plant:
  kind: arm            # the Doosan A0509 in PyBullet
  mode: physics        # velocity motors at 240 Hz, the arm lags as a real one does
  # q* (deg): chosen by `twin plan-desired runs/real/exp5.yaml` (seed 0, 300 samples): the desired and start
  # poses, the straight path between them and a tube of +-0.25 m / +-15 deg around it are inside every limit
  # (DHPVS paths that converge leave the straight line by 0.16-0.24 m); the paper does not give q*.
  desired_joints_deg: [46.4, -8.5, 95.5, 0.0, 93.0, 147.5]
displacement: {t_m: [0.179, -0.397, 0.366], thetau_deg: [-2.8, -33.5, -34.4]}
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
      t_mm: [-0.4, 2.4, 0.4]
      r_deg: [0.0, -0.1, -0.1]
cell: cell.yaml   # the real cell's shared unknowns (camera, sensor, the arm's look): one draw per sample for every experiment
uncertain:   # what the paper does not give; `twin replay 5 --ensemble K` samples it (docs/ensembles.md)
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
  # `twin plan-desired runs/real/exp5.yaml --samples 300 --seed 0 --top 5` (the first is plant.desired_joints_deg).
  plant.desired_joints_deg:
    choice:
      - [46.4, -8.5, 95.5, 0.0, 93.0, 147.5]
      - [38.0, 8.5, 81.8, 0.0, 89.7, 155.4]
      - [-37.3, -8.8, 102.7, 0.0, 86.0, 295.5]
      - [-62.4, 20.7, 80.9, 0.1, 78.4, 337.1]
      - [-64.6, 5.7, 71.8, 0.1, 102.5, 345.6]
  # The four people's positions along their paths when the run starts (the paper: "moving freely"):
  # each phase drawn over one cycle of its path from this seed.
  scene.params.people_phase_seed: seed

# A small version of runs/sim/table1.yaml for CI and smoke tests: 3 poses x 3 difficulties x 3
# methods = 27 runs at 96 px per lens with a 150-iteration cap. Same scene, seed and pose sampling
# as table1.yaml, so its 3 desired poses and their starts are table1's first three (the expansion
# draws pose by pose from one generator). `twin campaign runs/sim/table1-small.yaml --workers 2`.
campaign: table1-small
title: "Table I protocol, small: 3 poses x 3 difficulties x 3 methods, house scene, W = 96"
scene: {name: house, seed: 0}
n_poses: 3
seed: 2023

poses:
  height_m: [1.1, 1.5]
  clearance_m: 0.5
  start_clearance_m: 0.3
  path_clearance_m: 0.25
  min_separation_m: 0.8
  yaw_deg: [-180, 180]
  roll_pitch_deg: 5.0
  max_tries: 20000

difficulties:
  d1: {t_range_m: [0.0, 0.33], r_range_deg: [0.0, 7.5]}
  d2: {t_range_m: [0.33, 0.66], r_range_deg: [7.5, 15.0]}
  d3: {t_range_m: [0.66, 1.0], r_range_deg: [15.0, 22.5]}

methods: [dhpvs, hpvs-c1, hpvs-c2]

run:
  camera: {width: 96}
  feature: {blur_sigma_px: 1.0, rho_m: 1.0}
  control: {law: gn, gain: 30.0, L_at: current}   # lambda * dt = 1 per iteration (see table1.yaml)
  loop: {max_iterations: 150, frame_period_s: 0.0333333333, stall_window: 30, stall_rel: 0.01}

paper:                      # Table I as printed (see table1.yaml)
  dhpvs:
    d1: {cs: 100, tl: 0.41, ta: 1.12, cn: 2.92}
    d2: {cs: 88, tl: 1.43, ta: 4.50, cn: 3.04}
    d3: {cs: 71, tl: 2.44, ta: 7.30, cn: 2.54}
  hpvs-c1:
    d1: {cs: 88, tl: 0.64, ta: 1.37, cn: 5.12}
    d2: {cs: 71, tl: 2.29, ta: 5.10, cn: 4.83}
    d3: {cs: 65, tl: 4.45, ta: 27.19, cn: 5.19}
  hpvs-c2:
    d1: {cs: 100, tl: 0.66, ta: 1.71, cn: 5.34}
    d2: {cs: 71, tl: 2.39, ta: 5.85, cn: 4.90}
    d3: {cs: 35, tl: 4.07, ta: 8.21, cn: 4.99}

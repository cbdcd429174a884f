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

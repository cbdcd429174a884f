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

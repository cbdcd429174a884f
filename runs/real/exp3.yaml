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

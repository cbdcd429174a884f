# Table I (table1.yaml) drawn with renderer 'gl' (OpenGL on EGL) instead of TinyRenderer: the same
# protocol, poses and starts; `twin campaign runs/sim/table1-gl.yaml --workers 2`. Needs pip install 'twin[gl]'.
#
# The paper's simulation protocol (Sec. IV, Table I) as a campaign: `twin campaign runs/sim/table1.yaml`.
#
# A free-flying DH camera in the `house` scene; 17 desired poses drawn from `seed` throughout the
# scene's free boxes (collision-free, with clearance); for each, three initial displacements of
# increasing difficulty (the paper's Delta r = (Delta t, Delta theta*u), each component of the
# given magnitude range with a random sign); DHPVS, HPVS_c1 and HPVS_c2 from the same starts;
# rho = 1 m for every pixel. 17 x 3 x 3 = 153 runs, ids p01-d1-dhpvs ... p17-d3-hpvs-c2.
# The expansion (order of the draws, the resampling of poses that miss the free space) is in
# twin/apps/campaign.py's docstring; `twin campaign FILE --dry-run` prints it.
# Units: m and deg.
campaign: table1-gl
title: "Simulation evaluation (paper Sec. IV, Table I): 17 poses x 3 difficulties x 3 methods, house scene"
scene: {name: house, seed: 0}
n_poses: 17
seed: 2023                  # the campaign's one generator: same file + seed -> same runs -> same table

poses:
  height_m: [1.1, 1.5]      # rig-origin height (world z; house free boxes: 1.1-1.9, shell 0-2.6): room for d3 up and down
  clearance_m: 0.5          # desired pose: the whole camera (rig origin, body, lenses) >= 0.5 m from every obstacle
  start_clearance_m: 0.3    # start pose: rig origin in the scene (cell box), whole camera >= 0.3 m from every obstacle
  path_clearance_m: 0.25    # and the rig origin's straight line start -> desired keeps >= 0.25 m; null = off
  min_separation_m: 0.8     # desired poses >= 0.8 m apart ("distributed throughout the scene")
  yaw_deg: [-180, 180]      # uniform yaw about world z (the lenses look horizontally at yaw = roll = pitch = 0)
  roll_pitch_deg: 5.0       # roll and pitch uniform in +-5 deg
  max_tries: 20000

difficulties:               # paper: d1 +-[0, 0.33] m^3, +-[0, 7.5] deg^3; d2 [0.33, 0.66], [7.5, 15]; d3 [0.66, 1.0], [15, 22.5]
  d1: {t_range_m: [0.0, 0.33], r_range_deg: [0.0, 7.5]}
  d2: {t_range_m: [0.33, 0.66], r_range_deg: [7.5, 15.0]}
  d3: {t_range_m: [0.66, 1.0], r_range_deg: [15.0, 22.5]}

methods: [dhpvs, hpvs-c1, hpvs-c2]

run:                        # passed into every run (same fields as a run file's sections)
  camera: {width: 200}
  render: {renderer: gl}
  feature: {blur_sigma_px: 1.0, rho_m: 1.0}   # paper: rho = 1 m for every pixel
  # GN, v = -lambda L+ e in 1/s, integrated over one frame period: lambda * dt = 30 / 30 = 1 per
  # iteration, i.e. one full Gauss-Newton step per acquisition, as the paper's simulator most likely
  # applied it. Measured on the house's first pose (W = 96): the same outcomes as lambda * dt = 0.5
  # (gain 15) in about half the iterations (d2: ~105 vs ~200), as the feasibility study found.
  control: {law: gn, gain: 30.0, L_at: current}
  # stall rule: best |e|^2 improved < 1 % over 30 iterations -> converged / local minimum (by the CS
  # criterion); 300 iterations cap the runs that neither converge nor stall.
  loop: {max_iterations: 300, frame_period_s: 0.0333333333, stall_window: 30, stall_rel: 0.01}
  # sensor: default ideal (no noise, exposure or vignetting), as the paper's Unity simulator

paper:                      # Table I as printed: CS (%), TL, TA, CN. TL reads as m (the caption's "cm"
  # cannot be: d1 displacements alone reach 0.57 m); TA as printed, unit unclear (see twin/apps/table.py).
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

uncertain:   # what the paper does not give; `twin campaign runs/sim/table1-gl.yaml --ensemble K` samples it (docs/ensembles.md)
  # Which 17 poses: the paper's were random too, and CS is a rate over 17 runs. Each sample draws its own
  # pose set (desired poses and starts) from this seed with the protocol above.
  campaign.seed: seed
  # The paper's synthetic house is not published: its surface detail is unknown. texture_scale and
  # texture_detail span both texture versions the twin's scenes have had (today: 4 and 0; version 1: 1 and 1,
  # with which DHPVS converged in 0 of 17 d3 runs instead of 59 %, docs/table1.md). Detail takes 3 levels and
  # the texture seed 4 values so that the texture cache serves repeated samples.
  scene.params.texture_scale: {uniform: [1.0, 4.0]}
  scene.params.texture_detail: {choice: [0.0, 0.5, 1.0]}
  scene.seed: {choice: [0, 1, 2, 3]}

# The real cell of the paper's six experiments (Sec. V): one Doosan A0509, one Insta360 ONE X2, one
# implementation of the law. What the twin does not know about them is declared here once; the run files
# runs/real/exp*.yaml name this file (`cell: cell.yaml`). An ensemble over several experiments
# (`twin replay all --ensemble K`) draws these unknowns once per sample k, for every experiment and method
# (one camera per sample); each run file's own `uncertain:` holds what differs between experiments (q*,
# the scene's texture, people, light timing, the noise seed), drawn once per (experiment, k).
title: "The real cell: one camera, one arm, one implementation"
uncertain:
  # Vignetting of the camera's output, V = 1 - s (theta / 95.5 deg)^2: from perfect lens-shading
  # correction (0) to the raw fall-off of a consumer dual fisheye -- Insta360 ONE raw DNG: relative
  # illumination 0.58-0.71 at 80 deg off axis (Larouche et al., arXiv 2305.07103), s = 0.41-0.60 in this
  # law. Whether the ONE X2's live stream corrects it in camera is not documented: anything in between.
  sensor.vignetting_strength: {uniform: [0.0, 0.6]}
  # Defocus PSF at 160 px per lens (lens MTF, demosaicing, stream compression): the realistic preset's
  # 0.5 px is an estimate; from a sharp (0.25 px) to a soft (1 px) stream.
  sensor.defocus_sigma_px: {uniform: [0.25, 1.0]}
  # Auto-exposure target: 18 % grey is 118 DN in sRGB; cameras bias their metering by ~ +-1/3 EV (100-140 DN).
  sensor.ae_target_dn: {uniform: [100.0, 140.0]}
  # Auto-exposure lag: consumer video AE settles in ~0.5-2 s, tau 0.2-0.8 s (preset 0.4 s).
  sensor.ae_time_constant_s: {uniform: [0.2, 0.8]}
  # Response of lens c2 relative to c1 (two sensors, two lenses): the preset's 4 % difference is a guess;
  # 0.92-1.04 spans 8 % darker to 4 % brighter.
  sensor.lens_gain.1: {uniform: [0.92, 1.04]}
  # The arm in its own images: the twin draws the arm untextured, Lambertian white and grey (robots/a0509); the
  # real one's look (paint sheen, highlights, cables) is not measured. Left out of s and L (feature.self_mask, the default) its
  # pixels cannot pull the law; counted, as the paper's code counts every pixel, they do as the twin draws them.
  feature.self_mask: {choice: [true, false]}
  # The arm's paint: Doosan sells the A0509 white and blue (robots/a0509/README.md); which one the paper's
  # arm wore is not said. Both are the vendor's colours on the vendor's meshes.
  scene.params.arm_finish: {choice: [white, blue]}
  # The loop's gain: the run files stream velocities at 30 Hz with lambda = 15 1/s, half a Gauss-Newton step
  # per image; the authors' code moved a quarter of a step per image (gain 0.8 x 0.3 s), its later launch file
  # has lambda = 0.9 (reference implementations). A step fraction of 0.2-0.6 per image at 30 Hz: 6-18 1/s.
  control.gain: {uniform: [6.0, 18.0]}
  # One frame of command latency or none: the controller may apply image k's twist while image k+1 is taken.
  plant.latency_frames: {choice: [0, 1]}
  # The twin's own limits (twin/safety.py), which the paper does not give and the real controller's
  # singularity handling does not tell: the manipulability bound from 1.4 % to 14 % of the `ready` value
  # (0.074 m^3; the default 0.005 is 7 %), collision margins from touching to 2 cm around Doosan's already
  # conservative capsules, and the lens height over the table from 0 to 10 cm.
  safety.manipulability_min: {uniform: [0.001, 0.01]}
  safety.env_collision_margin_m: {uniform: [0.0, 0.02]}
  safety.self_collision_margin_m: {uniform: [0.0, 0.02]}
  safety.min_height_table_m: {uniform: [0.0, 0.1]}

# Insta360 ONE X2 dual-hemispherical rig on the Doosan A0509 flange (link6).
#
# Units: lengths in metres, pixel quantities in pixels, angles in degrees.
# Pixel convention: pixel centres at integer coordinates, (0, 0) is the centre of the
#   top-left pixel, u grows along columns (right), v along rows (down) -- as OpenCV and ViSP.
# Intrinsics: unified central projection model (UCM, paper eqs. 3-5), one set per lens:
#   au, av (generalised focal lengths, px), u0, v0 (principal point, px), xi (mirror parameter),
#   width, height (the calibrated image of that lens, px), fov_deg (full field of view).
#   Source: a real ONE X2 calibration of the paper's group (dual 2304 x 1152 image, each lens one
#   1152 x 1152 half; lens c2's u0 is given here in its own half). cam0 -> c1, cam1 -> c2 (our
#   reading: the file does not name the lenses front/back).
# Extrinsics: T_flange_lens = pose of each lens frame in the flange frame (flange_T_lens), which
#   the paper takes as the rig frame F_Theta. Rotation convention: unit quaternion (x, y, z, w),
#   Hamilton, active rotation lens -> flange (scipy.spatial.transform.Rotation.from_quat).
#   Alternatively a lens may give `thetau_deg: [rx, ry, rz]` (rotation vector theta*u in degrees)
#   instead of `quaternion_xyzw`; exactly one of the two.
#   Source: the lens poses the paper gives in Sec. V, at the calibration's full precision.
format: twin-dh-rig/1
name: insta360_one_x2
rig_frame: flange
lenses:
  - name: c1
    intrinsics:
      au: 905.63493
      av: 907.68850
      u0: 577.15881
      v0: 579.63735
      xi: 1.60230
      width: 1152
      height: 1152
      fov_deg: 191.0
    T_flange_lens:
      translation_m: [0.1620937389, -0.0148384205, 0.0658654156]
      quaternion_xyzw: [0.5114154888, -0.5110465205, 0.4793611152, 0.4974922843]
  - name: c2
    intrinsics:
      au: 922.516889
      av: 924.37605
      u0: 577.15881
      v0: 577.50644
      xi: 1.63172
      width: 1152
      height: 1152
      fov_deg: 191.0
    T_flange_lens:
      translation_m: [0.158043091, 0.004391066807, 0.06439958172]
      quaternion_xyzw: [-0.4799787781, 0.4987374847, 0.5092590001, 0.5114064576]

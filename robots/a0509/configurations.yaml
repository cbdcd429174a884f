# Named joint configurations of the Doosan A0509 (+ Insta360 ONE X2 rig), joint_1 .. joint_6.
# Units: degrees (twin.world.robot.A0509.named_configuration returns radians).
# Flange = link_6 origin; "base" = base_link; heights are above base_link.
#   zero : the arm straight up, flange 1.0555 m above the base (robots/a0509/README.md). Singular
#          (J3 = J5 = 0): manipulability 0; do not servo from here.
#   home : Doosan's homing pose (J3 = J5 = 90 deg): flange 0.367 m in front of the J1 axis, 0.440 m up,
#          pointing down; the camera then points back toward the base. Manipulability 0.055 m^3.
#   ready: the servoing pose. Elbow up, forearm inclined, wrist at J5 = 90 deg (farthest from the wrist
#          singularity), tool pointing down: flange at (0.553, 0.000, 0.396) m in the base frame; the
#          camera lies horizontal on the bracket pointing forward (+x), its lenses at ~0.33 m height,
#          0.715 m out, optical axes horizontal: c1 looks along +y (left), c2 along -y (right).
#          Manipulability 0.074 m^3 (15x the default safety threshold); closest non-adjacent pair
#          link_4-link_6 at 54 mm.
units: deg
configurations:
  zero: [0, 0, 0, 0, 0, 0]
  home: [0, 0, 90, 0, 90, 0]
  ready: [0, 27, 63, 0, 90, 180]

# Real experiment 5: the lab with four person-sized occluders walking deterministic scripted
# paths around the robot. A path is a polyline walked at speed_mps from phase_m (m along the
# path) at t = 0; closed paths loop, open paths go back and forth. Pose = f(t) only.
# people_phase_seed (an integer, default none) replaces every phase_m by one drawn uniformly over
# one cycle of its path from that seed (a run file sets it in scene.params).
format: twin-scene/1
base: lab
description: Robot cell with four people walking around the robot (experiment 5)
people:
  - name: person_1        # loop around the table, counter-clockwise
    path_m: [[-1.85, -1.35], [1.35, -1.35], [1.35, 1.45], [-1.85, 1.45]]
    closed: true
    speed_mps: 0.6
    phase_m: 0.0
  - name: person_2        # same loop, half a lap behind
    path_m: [[-1.85, -1.35], [1.35, -1.35], [1.35, 1.45], [-1.85, 1.45]]
    closed: true
    speed_mps: 0.6
    phase_m: 6.0
  - name: person_3        # back and forth along the west wall
    path_m: [[-2.6, -1.0], [-2.6, 1.0]]
    closed: false
    speed_mps: 0.45
    phase_m: 0.5
  - name: person_4        # back and forth along the workbench
    path_m: [[2.1, -0.9], [2.1, 0.9]]
    closed: false
    speed_mps: 0.35
    phase_m: 1.2

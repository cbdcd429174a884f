# Real experiment 6: a large hall, depth range ~1-20 m from the robot, metal ("specular") and
# glass ("transparent-looking") objects as far as TinyRenderer allows, ceiling lights switched
# off and on at given servo iterations.
#
# TinyRenderer limits (twin/world/scenes.py): no transparency and a view-independent, global
# specular term, so metal surfaces carry baked highlights in their texture (kind metal) and glass
# panels are light, low-contrast textures (kind glass) in dark frames. "Lights off" lowers the
# ambient and diffuse coefficients (light_schedule.off) from the given iteration on.
# Format twin-scene/1 (see lab.yaml). Units: m, deg.
format: twin-scene/1
description: Hall 24 x 14 x 7 m, robot on a pedestal near the west end (experiment 6)
floor_z: 0.0
max_cell_m: 3.0

# Every tile_m below is multiplied by texture_scale: a texture's lowest frequency is one cycle per
# tile, so 4 makes surfaces vary over metres rather than decimetres (low-frequency-dominated
# content; see twin/world/textures.py and the README's "Scene content").
texture_scale: 4.0

shell:
  min_m: [-4.0, -7.0, 0.0]
  max_m: [20.0, 7.0, 7.0]
  wall_thickness_m: 0.3
  textures:
    floor: {kind: concrete, tile_m: 3.0}
    ceiling: {kind: metal, tile_m: 4.0}
    walls: {kind: wall, tile_m: 3.0}

robot_mount:
  name: pedestal
  type: pedestal
  size_m: [0.6, 0.6, 0.8]
  position_m: [0.0, 0.0]
  yaw_deg: 0.0
  base_offset_m: [0.0, 0.0]
  texture: {kind: metal, tile_m: 1.0}

light:
  direction: [0.3, 0.2, 0.93]
  color: [1.0, 1.0, 1.0]
  ambient: 0.6
  diffuse: 0.5
  specular: 0.0

light_schedule:            # ceiling lights: off from iteration 60, on again from 120 (quote on/off: YAML booleans)
  "off": {ambient: 0.3, diffuse: 0.15}
  events:
    - {iteration: 60, state: "off"}
    - {iteration: 120, state: "on"}

cell_box: {min_m: [-3.9, -6.9, 0.02], max_m: [19.9, 6.9, 6.9]}
free_boxes:
  - {name: workspace, min_m: [0.1, -0.6, 1.05], max_m: [0.9, 0.6, 1.6]}
  - {name: hall, min_m: [2.0, -3.0, 2.8], max_m: [15.0, 3.0, 4.5]}   # above the objects

wall_items:
  - {name: sign_w1, wall: west, at_m: [-3.0, 2.5], size_m: [2.0, 1.2]}
  - {name: sign_w2, wall: west, at_m: [3.0, 2.2], size_m: [1.5, 1.0]}
  - {name: door_w, wall: west, at_m: [0.0, 1.8], size_m: [3.0, 3.6], depth_m: 0.05, texture: {kind: metal, tile_m: 3.0}}
  - {name: sign_e1, wall: east, at_m: [0.0, 3.5], size_m: [4.0, 2.0]}
  - {name: gate_e, wall: east, at_m: [-4.0, 2.0], size_m: [4.0, 4.0], depth_m: 0.05, texture: {kind: metal, tile_m: 4.0}}
  - {name: window_n1, wall: north, at_m: [4.0, 5.0], size_m: [5.0, 1.5], depth_m: 0.03, texture: {kind: glass, tile_m: 5.0}}
  - {name: window_n2, wall: north, at_m: [13.0, 5.0], size_m: [5.0, 1.5], depth_m: 0.03, texture: {kind: glass, tile_m: 5.0}}
  - {name: poster_s1, wall: south, at_m: [2.0, 2.0], size_m: [1.2, 1.6]}
  - {name: poster_s2, wall: south, at_m: [6.5, 2.2], size_m: [2.0, 1.2]}

objects:
  # near the robot (1-3 m)
  - {name: workbench_1, type: workbench, size_m: [1.6, 0.8, 0.9], position_m: [1.4, -1.6], yaw_deg: 0}
  - {name: toolcart_1, type: cabinet, size_m: [0.6, 0.5, 1.0], position_m: [-1.2, 1.4], texture: {kind: metal}}
  - {name: crate_1, type: crate, size_m: [0.8, 0.8, 0.8], position_m: [2.2, 1.5], yaw_deg: 20}
  - {name: crate_2, type: crate, size_m: [0.6, 0.6, 0.6], position_m: [2.2, 1.5, 0.8], yaw_deg: 35}
  # pillars every 5 m
  - {name: pillar_1, type: pillar, size_m: [0.5, 0.5, 7.0], position_m: [3.0, -4.0]}
  - {name: pillar_2, type: pillar, size_m: [0.5, 0.5, 7.0], position_m: [8.0, -4.0]}
  - {name: pillar_3, type: pillar, size_m: [0.5, 0.5, 7.0], position_m: [13.0, -4.0]}
  - {name: pillar_4, type: pillar, size_m: [0.5, 0.5, 7.0], position_m: [18.0, -4.0]}
  - {name: pillar_5, type: pillar, size_m: [0.5, 0.5, 7.0], position_m: [3.0, 4.0]}
  - {name: pillar_6, type: pillar, size_m: [0.5, 0.5, 7.0], position_m: [8.0, 4.0]}
  - {name: pillar_7, type: pillar, size_m: [0.5, 0.5, 7.0], position_m: [13.0, 4.0]}
  - {name: pillar_8, type: pillar, size_m: [0.5, 0.5, 7.0], position_m: [18.0, 4.0]}
  # storage racks along the north wall
  - {name: rack_1, type: rack, size_m: [3.0, 0.9, 2.6], position_m: [1.0, 6.4], yaw_deg: 180, shelves: 3}
  - {name: rack_2, type: rack, size_m: [3.0, 0.9, 2.6], position_m: [5.5, 6.4], yaw_deg: 180, shelves: 3}
  - {name: rack_3, type: rack, size_m: [3.0, 0.9, 2.6], position_m: [10.5, 6.4], yaw_deg: 180, shelves: 3}
  - {name: rack_4, type: rack, size_m: [3.0, 0.9, 2.6], position_m: [15.5, 6.4], yaw_deg: 180, shelves: 3}
  # metal ("specular") machines and tanks
  - {name: machine_1, type: machine, size_m: [2.0, 1.5, 1.8], position_m: [5.0, -5.8]}
  - {name: machine_2, type: machine, size_m: [1.5, 1.2, 2.2], position_m: [8.0, -0.5], yaw_deg: 15}
  - {name: tank_1, type: tank, size_m: [1.2, 1.2, 3.0], position_m: [16.5, -1.5]}
  - {name: tank_2, type: tank, size_m: [1.0, 1.0, 2.4], position_m: [16.5, 1.0]}
  - {name: cabinet_1, type: cabinet, size_m: [1.2, 0.6, 2.0], position_m: [-3.6, -4.5], yaw_deg: 90, texture: {kind: metal}}
  # glass office in the south-east
  - {name: glass_1, type: glass_panel, size_m: [4.0, 0.05, 2.8], position_m: [12.0, -3.4]}
  - {name: glass_2, type: glass_panel, size_m: [3.5, 0.05, 2.8], position_m: [10.0, -5.2], yaw_deg: 90}
  - {name: desk_g, type: desk, size_m: [1.4, 0.7, 0.75], position_m: [12.5, -5.6]}
  - {name: glass_3, type: glass_panel, size_m: [3.0, 0.05, 2.2], position_m: [4.5, 2.0], yaw_deg: 0}
  # far end
  - {name: crates_far, type: crate, size_m: [2.0, 1.2, 1.5], position_m: [19.0, 5.0]}
  - {name: forklift_1, type: machine, size_m: [1.2, 2.2, 2.0], position_m: [14.0, 2.5], yaw_deg: 10, texture: {kind: dark}}
  # ceiling lights (3 rows x 5)
  - {name: lamp_1, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [0.0, -4.0, 6.945]}
  - {name: lamp_2, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [4.5, -4.0, 6.945]}
  - {name: lamp_3, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [9.0, -4.0, 6.945]}
  - {name: lamp_4, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [13.5, -4.0, 6.945]}
  - {name: lamp_5, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [18.0, -4.0, 6.945]}
  - {name: lamp_6, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [0.0, 0.0, 6.945]}
  - {name: lamp_7, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [4.5, 0.0, 6.945]}
  - {name: lamp_8, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [9.0, 0.0, 6.945]}
  - {name: lamp_9, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [13.5, 0.0, 6.945]}
  - {name: lamp_10, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [18.0, 0.0, 6.945]}
  - {name: lamp_11, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [0.0, 4.0, 6.945]}
  - {name: lamp_12, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [4.5, 4.0, 6.945]}
  - {name: lamp_13, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [9.0, 4.0, 6.945]}
  - {name: lamp_14, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [13.5, 4.0, 6.945]}
  - {name: lamp_15, type: lamp, size_m: [2.0, 0.4, 0.05], position_m: [18.0, 4.0, 6.945]}

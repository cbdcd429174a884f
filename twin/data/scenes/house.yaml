# The paper's simulation protocol: a house with several rooms, furniture, decorations and lights,
# visited by a free-flying rig (no robot). Footprint 12 x 9 m, ceiling 2.6 m; rooms: living room
# (x 0-7, y 0-6), study (x 0-7, y 6-9), kitchen (x 7-12, y 0-4.5), bedroom (x 7-12, y 4.5-9),
# connected by door openings in the inner walls.
# Format twin-scene/1 (see lab.yaml). Units: m, deg.
format: twin-scene/1
description: House with living room, study, kitchen and bedroom (simulation protocol)
floor_z: 0.0
max_cell_m: 2.0

# Every tile_m below is multiplied by texture_scale: a texture's lowest frequency is one cycle per
# tile, so 4 makes surfaces vary over metres rather than decimetres (low-frequency-dominated
# content; see twin/world/textures.py and the README's "Scene content").
texture_scale: 4.0

shell:
  min_m: [0.0, 0.0, 0.0]
  max_m: [12.0, 9.0, 2.6]
  wall_thickness_m: 0.2
  textures:
    floor: {kind: wood, tile_m: 2.0}
    ceiling: {kind: ceiling, tile_m: 2.0}
    walls: {kind: wall, tile_m: 2.0}

inner_walls:               # axis: direction the wall runs; at_m: its other coordinate
  - name: wall_living_kitchen
    axis: y
    at_m: 7.0
    span_m: [0.0, 9.0]
    thickness_m: 0.12
    openings: [{center_m: 2.25, width_m: 0.9, height_m: 2.1}, {center_m: 7.5, width_m: 0.9, height_m: 2.1}]
    texture: {kind: wall, tile_m: 2.0, variant: 1}
  - name: wall_kitchen_bedroom
    axis: x
    at_m: 4.5
    span_m: [7.06, 12.0]
    thickness_m: 0.12
    openings: [{center_m: 8.0, width_m: 0.9, height_m: 2.1}]
    texture: {kind: wall, tile_m: 2.0, variant: 2}
  - name: wall_living_study
    axis: x
    at_m: 6.0
    span_m: [0.0, 6.94]
    thickness_m: 0.12
    openings: [{center_m: 3.5, width_m: 1.4, height_m: 2.1}]
    texture: {kind: wall, tile_m: 2.0, variant: 2}

light:
  direction: [0.4, 0.3, 0.87]
  color: [1.0, 1.0, 1.0]
  ambient: 0.6
  diffuse: 0.5
  specular: 0.0

free_boxes:                # the rig's sampling regions, >= ~0.3 m from furniture
  - {name: living_room, min_m: [1.5, 1.6, 1.1], max_m: [5.8, 4.8, 1.9]}
  - {name: study, min_m: [1.0, 6.7, 1.1], max_m: [5.0, 7.9, 1.9]}
  - {name: kitchen, min_m: [7.8, 0.9, 1.2], max_m: [10.6, 3.8, 1.9]}
  - {name: bedroom, min_m: [7.8, 5.9, 1.1], max_m: [11.2, 7.8, 1.9]}

wall_items:
  - {name: window_living, wall: south, at_m: [5.6, 1.5], size_m: [1.6, 1.2], depth_m: 0.03, texture: {kind: glass, tile_m: 1.6}}
  - {name: painting_living_1, wall: south, at_m: [3.2, 1.55], size_m: [1.2, 0.7]}
  - {name: painting_living_2, wall: west, at_m: [1.6, 1.6], size_m: [0.6, 0.8]}
  - {name: window_study, wall: west, at_m: [7.5, 1.5], size_m: [1.2, 1.1], depth_m: 0.03, texture: {kind: glass, tile_m: 1.2}}
  - {name: poster_study, wall: north, at_m: [3.0, 1.6], size_m: [0.7, 1.0]}
  - {name: window_kitchen, wall: east, at_m: [2.0, 1.6], size_m: [1.4, 0.9], depth_m: 0.03, texture: {kind: glass, tile_m: 1.4}}
  - {name: clock_kitchen, wall: south, at_m: [9.5, 1.9], size_m: [0.35, 0.35]}
  - {name: window_bedroom, wall: east, at_m: [6.8, 1.5], size_m: [1.2, 1.2], depth_m: 0.03, texture: {kind: glass, tile_m: 1.2}}
  - {name: painting_bedroom, wall: north, at_m: [9.8, 1.5], size_m: [1.4, 0.6]}

objects:
  # living room
  - {name: sofa, type: sofa, size_m: [2.2, 0.9, 0.85], position_m: [3.2, 0.5]}
  - {name: coffee_table, type: table, size_m: [1.1, 0.6, 0.42], position_m: [3.2, 1.9]}
  - {name: rug_living, type: rug, size_m: [2.8, 2.0, 0.01], position_m: [3.2, 2.0]}
  - {name: tv_cabinet, type: cabinet, size_m: [1.8, 0.45, 0.55], position_m: [3.5, 5.7]}
  - {name: tv, type: tv, size_m: [1.2, 0.06, 0.7], position_m: [3.5, 5.8, 0.55]}
  - {name: bookshelf_living, type: shelf, size_m: [1.4, 0.35, 2.0], position_m: [0.2, 3.6], yaw_deg: -90, shelves: 5}
  - {name: armchair, type: sofa, size_m: [0.9, 0.85, 0.85], position_m: [0.9, 1.0], yaw_deg: -40}
  - {name: plant_living_1, type: plant, size_m: [0.5, 0.5, 1.4], position_m: [6.5, 0.45]}
  - {name: plant_living_2, type: plant, size_m: [0.4, 0.4, 1.1], position_m: [0.4, 5.5]}
  - {name: side_table, type: table, size_m: [0.5, 0.5, 0.55], position_m: [4.75, 0.45]}
  - {name: lamp_living, type: lamp, size_m: [0.8, 0.8, 0.04], position_m: [3.5, 3.0, 2.555]}
  # study
  - {name: desk_study, type: desk, size_m: [1.4, 0.7, 0.75], position_m: [1.2, 8.6]}
  - {name: chair_study, type: chair, size_m: [0.46, 0.46, 0.9], position_m: [1.2, 8.1], texture: {kind: fabric}}
  - {name: monitor_study, type: tv, size_m: [0.55, 0.05, 0.35], position_m: [1.2, 8.85, 0.75]}
  - {name: shelf_study, type: shelf, size_m: [1.6, 0.35, 2.0], position_m: [5.3, 8.8], yaw_deg: 180, shelves: 5}
  - {name: cabinet_study, type: cabinet, size_m: [0.6, 0.5, 1.1], position_m: [6.55, 8.7], texture: {kind: metal}}
  - {name: lamp_study, type: lamp, size_m: [0.6, 0.6, 0.04], position_m: [3.5, 7.5, 2.555]}
  # kitchen
  - {name: counter, type: counter, size_m: [3.0, 0.65, 0.9], position_m: [11.6, 2.0], yaw_deg: 90, texture: {kind: wood, variant: 2}}
  - {name: upper_cabinets, type: cabinet, size_m: [3.0, 0.35, 0.7], position_m: [11.8, 2.0, 1.5], yaw_deg: 90}
  - {name: fridge, type: cabinet, size_m: [0.7, 0.7, 1.85], position_m: [11.6, 3.95], texture: {kind: metal}}
  - {name: dining_table, type: table, size_m: [1.4, 0.9, 0.75], position_m: [9.0, 2.2]}
  - {name: chair_k1, type: chair, size_m: [0.45, 0.45, 0.9], position_m: [8.6, 1.45], texture: {kind: fabric}}
  - {name: chair_k2, type: chair, size_m: [0.45, 0.45, 0.9], position_m: [9.4, 1.45], texture: {kind: fabric}}
  - {name: chair_k3, type: chair, size_m: [0.45, 0.45, 0.9], position_m: [8.6, 2.95], yaw_deg: 180, texture: {kind: fabric}}
  - {name: chair_k4, type: chair, size_m: [0.45, 0.45, 0.9], position_m: [9.4, 2.95], yaw_deg: 180, texture: {kind: fabric}}
  - {name: plant_kitchen, type: plant, size_m: [0.4, 0.4, 1.0], position_m: [7.4, 0.4]}
  - {name: lamp_kitchen, type: lamp, size_m: [0.8, 0.4, 0.04], position_m: [9.0, 2.2, 2.555]}
  # bedroom
  - {name: bed, type: bed, size_m: [1.6, 2.0, 1.0], position_m: [10.0, 7.95]}
  - {name: nightstand_1, type: cabinet, size_m: [0.45, 0.4, 0.5], position_m: [8.85, 8.75]}
  - {name: nightstand_2, type: cabinet, size_m: [0.45, 0.4, 0.5], position_m: [11.15, 8.75]}
  - {name: wardrobe, type: cabinet, size_m: [1.8, 0.6, 2.1], position_m: [10.2, 4.86]}
  - {name: rug_bedroom, type: rug, size_m: [2.2, 1.4, 0.01], position_m: [10.0, 6.3]}
  - {name: plant_bedroom, type: plant, size_m: [0.45, 0.45, 1.2], position_m: [7.45, 8.5]}
  - {name: lamp_bedroom, type: lamp, size_m: [0.6, 0.6, 0.04], position_m: [9.5, 6.8, 2.555]}

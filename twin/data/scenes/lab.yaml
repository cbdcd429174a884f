# The real cell: the Doosan A0509 on a table in a ~6 x 5 x 3 m lab (furniture, shelves, posters).
#
# Format twin-scene/1 (twin/world/scenes.py). Units: m, deg. World frame: z up, floor at z = 0,
# origin at the centre of the room. Texture specs: {kind, tile_m (m per texture repeat; the
# 512-texel textures give ~4 mm per texel at tile_m 2), variant (0-2, default from the name),
# size, blur_px}. Object "front" (shelves, chairs, sofas, beds) faces local +y; yaw_deg turns it.
format: twin-scene/1
description: Robot cell - A0509 on a table in a 6 x 5 x 3 m lab
floor_z: 0.0
max_cell_m: 2.0            # mesh faces are split into cells of at most this size

# Every tile_m below is multiplied by texture_scale: a texture's lowest frequency is one cycle per
# tile, so 4 makes surfaces vary over metres rather than decimetres (low-frequency-dominated
# content; see twin/world/textures.py and the README's "Scene content").
texture_scale: 4.0
# Surface detail of every texture, 0..1 (twin/world/textures.py): 0 [default] today's low-frequency
# spectra; 1 texture version 1's natural-image spectra (slopes 0.8 lower, 2-8 texel blur). With
# texture_scale 1 and texture_detail 1 a scene has the surfaces of texture version 1.
# texture_detail: 0.0
# The room's size and depth range (twin/world/catalog.py expand_room): the shell's horizontal extent times
# room_scale (0.8-4) about its centre; what stands against a wall moves with it, the rest scales about the
# centre; the robot's table, the free boxes, the people and the lights stay. Default 1: the room above.
# room_scale: 1.0
# Large low-frequency structures: `count` flat panels on the walls, each the wall texture brightened or
# darkened by `contrast` (gain 1 +- contrast), sides uniform in size_m, placed from `seed`. Default: none.
# wall_panels: {count: 0, contrast: 0.3, size_m: [1.0, 2.5], seed: 0}
# The arm's paint (robots/a0509/README.md): white [default], Doosan's white A0509; blue, its blue
# variant. Which one the real arm wears is not known.
# arm_finish: white

shell:                     # the room interior (floor, ceiling, 4 walls)
  min_m: [-3.0, -2.5, 0.0]
  max_m: [3.0, 2.5, 3.0]
  wall_thickness_m: 0.2
  textures:
    floor: {kind: floor, tile_m: 2.0}
    ceiling: {kind: ceiling, tile_m: 2.0}
    walls: {kind: wall, tile_m: 2.0}

robot_mount:               # the A0509 base sits on the top of this table
  name: table
  type: table
  size_m: [1.2, 0.8, 0.8]
  position_m: [0.0, 0.0]
  yaw_deg: 0.0
  base_offset_m: [-0.35, 0.0]   # base centre relative to the table centre (arm reaches towards +x)
  texture: {kind: wood, tile_m: 1.0}

light:                     # TinyRenderer: one directional light + ambient; specular stays 0
  direction: [0.35, 0.25, 0.9]
  color: [1.0, 1.0, 1.0]
  ambient: 0.6
  diffuse: 0.5
  specular: 0.0

cell_box: {min_m: [-2.95, -2.45, 0.02], max_m: [2.95, 2.45, 2.95]}
free_boxes:                # where free-flying rig poses may be sampled (above the table)
  - {name: workspace, min_m: [-0.1, -0.6, 1.05], max_m: [0.7, 0.6, 1.6]}

wall_items:                # posters, boards, door, window: thin boxes 5 mm off a shell wall
  - {name: poster_n1, wall: north, at_m: [1.8, 1.9], size_m: [0.7, 1.0]}
  - {name: poster_n2, wall: north, at_m: [-2.6, 1.6], size_m: [0.5, 0.7]}
  - {name: poster_s1, wall: south, at_m: [-1.4, 1.6], size_m: [1.0, 0.7]}
  - {name: whiteboard, wall: south, at_m: [-0.1, 1.45], size_m: [1.0, 0.8], texture: {kind: ceiling}}
  - {name: poster_s2, wall: south, at_m: [2.4, 1.5], size_m: [0.8, 1.1]}
  - {name: poster_e1, wall: east, at_m: [0.2, 1.7], size_m: [1.2, 0.8]}
  - {name: door_east, wall: east, at_m: [-1.6, 1.05], size_m: [0.9, 2.1], depth_m: 0.04, texture: {kind: wood, tile_m: 1.0}}
  - {name: window_west, wall: west, at_m: [0.0, 1.6], size_m: [1.6, 1.1], depth_m: 0.03, texture: {kind: glass, tile_m: 1.6}}
  - {name: poster_w1, wall: west, at_m: [-1.3, 1.5], size_m: [0.6, 0.9]}
  - {name: poster_w2, wall: west, at_m: [1.3, 1.6], size_m: [0.7, 0.5]}

objects:
  # north wall (shelves face the room: yaw 180)
  - {name: shelf_1, type: shelf, size_m: [1.6, 0.4, 2.0], position_m: [-1.4, 2.28], yaw_deg: 180, shelves: 5}
  - {name: shelf_2, type: shelf, size_m: [1.2, 0.4, 1.8], position_m: [0.3, 2.28], yaw_deg: 180, shelves: 4}
  - {name: cabinet_1, type: cabinet, size_m: [0.9, 0.5, 1.1], position_m: [1.8, 2.23], texture: {kind: metal}}
  # south wall
  - {name: desk_1, type: desk, size_m: [1.6, 0.7, 0.75], position_m: [-1.4, -2.13]}
  - {name: chair_1, type: chair, size_m: [0.46, 0.46, 0.9], position_m: [-1.4, -1.95], yaw_deg: 180, texture: {kind: fabric}}
  - {name: monitor_1, type: tv, size_m: [0.55, 0.05, 0.35], position_m: [-1.4, -2.35, 0.75]}
  - {name: pc_1, type: box, size_m: [0.2, 0.45, 0.45], position_m: [-0.45, -2.2], texture: {kind: dark}}
  - {name: cabinet_2, type: cabinet, size_m: [1.0, 0.45, 1.9], position_m: [1.2, -2.25]}
  - {name: bin_1, type: box, size_m: [0.3, 0.3, 0.4], position_m: [0.3, -2.3], texture: {kind: dark}}
  # east wall
  - {name: workbench_1, type: workbench, size_m: [2.0, 0.5, 0.9], position_m: [2.73, 0.2], yaw_deg: 90}
  - {name: toolbox_1, type: box, size_m: [0.5, 0.3, 0.25], position_m: [2.7, 0.6, 0.9], yaw_deg: 90, texture: {kind: metal}}
  - {name: crate_1, type: crate, size_m: [0.5, 0.4, 0.4], position_m: [2.75, -0.3, 0.9], yaw_deg: 80}
  # west wall
  - {name: cabinet_3, type: cabinet, size_m: [0.5, 0.8, 1.2], position_m: [-2.72, -1.85], texture: {kind: metal}}
  - {name: plant_1, type: plant, size_m: [0.5, 0.5, 1.3], position_m: [-2.65, 1.85]}
  # ceiling lights (bright panels just below the ceiling)
  - {name: lamp_1, type: lamp, size_m: [1.2, 0.3, 0.04], position_m: [-1.5, -1.2, 2.955]}
  - {name: lamp_2, type: lamp, size_m: [1.2, 0.3, 0.04], position_m: [1.5, -1.2, 2.955]}
  - {name: lamp_3, type: lamp, size_m: [1.2, 0.3, 0.04], position_m: [-1.5, 1.2, 2.955]}
  - {name: lamp_4, type: lamp, size_m: [1.2, 0.3, 0.04], position_m: [1.5, 1.2, 2.955]}

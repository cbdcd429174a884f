"""PyBullet world: robot, scenes, textures, renderer (floor 2)."""

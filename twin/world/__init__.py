"""The PyBullet world: client, scenes, the robot, renderers; nothing here imports from the floors above."""

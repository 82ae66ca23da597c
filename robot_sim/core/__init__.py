"""The emulated robot, without Zenoh: PyBullet's arm and the controller's checks and deadlines."""

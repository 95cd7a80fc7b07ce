"""The simulated UR5e: model, PyBullet backend, satellite scenes, demonstrator and datasets."""

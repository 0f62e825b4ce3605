"""PyBullet stand-in world for the arm, camera and objects; scenarios; scripted demonstrator; data generation."""

"""The simulated drop world: PyBullet scene, release, cameras, microphone array and impact audio."""

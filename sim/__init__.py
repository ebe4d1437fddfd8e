"""The writing world: trajectories, brush and ink, writers (fast and pybullet arm), the camera
pipeline W(.), datasets of human writing, and the TorchRL environment.

``sim`` knows nothing of learning: it never imports ``hitl``, ``oracles`` or ``studies``.
"""

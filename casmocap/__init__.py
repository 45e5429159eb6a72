"""casmocap: skeleton posture reconstruction from optical motion capture."""

__version__ = "0.1.0"

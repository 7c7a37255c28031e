"""gops_dsacd: DSAC-D (Distributional Soft Actor-Critic with Diffusion Policy) and its baselines, GOPS-style."""

__version__ = "0.1.0"

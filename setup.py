from setuptools import find_packages, setup

setup(
    name="gops_dsacd",
    version="0.1.0",
    description="DSAC-D (Distributional Soft Actor-Critic with Diffusion Policy) and baselines in a GOPS-style framework",
    packages=find_packages(include=["gops_dsacd", "gops_dsacd.*"]),
    python_requires=">=3.10",
    # torch is left open on purpose: install torch==2.13.0 (CPU) first on a CPU machine, see README
    install_requires=[
        "torch>=2.4",  # fused Adam on CPU parameters (the optimizers are built before .to(device))
        "gymnasium[mujoco]>=1.1",  # 1.1: the vector envs' autoreset_mode
        "numpy>=1.24",
        "scikit-learn>=1.3",
        "pyyaml>=6",
        "tensorboard>=2.12",
        "tqdm>=4.60",
        "matplotlib>=3.7",
    ],
    extras_require={
        "test": ["pytest>=7", "pytest-xdist>=3"],  # make test runs the suite on two workers
        "ray": ["ray[default]>=2.9"],
        "render": ["pillow>=9", "pygame>=2.1"],
    },
)

import re

from setuptools import find_packages, setup

with open("gops_dsacd/__init__.py") as f:  # one place for the version (read, not imported: no torch at setup)
    VERSION = re.search(r'^__version__ = "([^"]+)"', f.read(), re.M).group(1)

setup(
    name="gops_dsacd",
    version=VERSION,
    description="DSAC-D (Distributional Soft Actor-Critic with Diffusion Policy) and baselines in a GOPS-style framework",
    packages=find_packages(include=["gops_dsacd", "gops_dsacd.*"]),
    python_requires=">=3.10",
    # torch is left open on purpose: install torch==2.13.0 (CPU) first on a CPU machine, see README
    install_requires=[
        "torch>=2.4",  # fused Adam on CPU parameters (the optimizers are built before .to(device))
        "gymnasium[mujoco]>=1.1",  # 1.1: the vector envs' autoreset_mode
        "numpy>=1.24",
        "scipy>=1.10",  # utils/return_distribution.py: Wasserstein-1 distances
        "pyyaml>=6",
        "tensorboard>=2.12",
        "tqdm>=4.60",
        "matplotlib>=3.7",
    ],
    extras_require={
        # make test runs the suite on two workers; scikit-learn is the reference of the mixture-entropy tests and
        # benchmark (the package itself does not import it)
        "test": ["pytest>=7", "pytest-xdist>=3", "scikit-learn>=1.3"],
        "ray": ["ray[default]>=2.9"],
        "render": ["pillow>=9", "pygame>=2.1"],
        # benchmarks/bench_dacer_vs_jax.py times our DACER update against a JAX one in the same run
        "jax_peer": ["jax[cpu]>=0.4.30"],
    },
)

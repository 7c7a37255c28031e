"""Algorithms by name ("SAC", "TD3", "DSACT", ...)."""
from __future__ import annotations

from typing import Any

from gops_dsacd.create_pkg.registry import Registry

ALG_REGISTRY = Registry("alg", "algorithm", takes_run_kwargs=True)
register = ALG_REGISTRY.register

register("SAC", "gops_dsacd.algorithm.sac:SAC")
register("TD3", "gops_dsacd.algorithm.td3:TD3")
register("DSACT", "gops_dsacd.algorithm.dsact:DSACT")
register("DACER", "gops_dsacd.algorithm.dacer:DACER")
register("DSACD", "gops_dsacd.algorithm.dsac_d:DSACD")


def create_alg(**kwargs: Any) -> Any:
    """The algorithm object (with its `networks`) for `kwargs["algorithm"]`; kwargs must have passed init_args."""
    from gops_dsacd.algorithm.base import AlgorithmBase  # lazy: torch

    alg = ALG_REGISTRY.create(kwargs["algorithm"], **kwargs)
    if not isinstance(alg, AlgorithmBase):  # the trainers failed later on a missing attribute ('networks')
        raise TypeError(f"alg {kwargs['algorithm']!r} ({ALG_REGISTRY.registered_by(kwargs['algorithm'])}) built a "
                        f"{type(alg).__name__}; allowed: an instance of gops_dsacd.algorithm.base.AlgorithmBase "
                        "(subclass it)")
    return alg

"""The pseudo-rigid-body model: robots, rotations, chain kinematics, loads, Hessian forms, scenes, the
batched equilibrium solve (Newton core, branch rule, stability), implicit sensitivities, feasible actuation
sets and scene configurations. Pure batched torch: no Hydra, h5py or Lightning."""

from morphnet.util.lazy import lazy_submodules

__getattr__ = lazy_submodules(__name__)

"""The toy env's registry entry (tests/real/toy_env.py has its dynamics), light as an entry point
of the ``realctl.envs`` group must be: the registry loads it at its own import."""

from real.env_registry import CONTINUOUS, Env

ENV = Env(
    "toy_drift",
    CONTINUOUS,
    "ToyDrift",
    (None, 0.0),
    robust_params=("gain",),
    robust_sweep={"sweep": (("gain", (0.05, 0.1, 0.2)),), "claim_eps": 0.0, "episodes": 8},
    dynamics="tests.real.toy_env:TOY",
)

"""Sample recordings made on the simulated rig (tests/data/make_samples.py says how).

- engagements-500rpm.mcap: three engagements at 500 rpm, 20/35/50 rpm, default model;
- hidden-parameters.mcap: the same on a rig with rig.k_rg 1240, rig.c_coupling_in 0.7;
- tripped.mcap: a run tripped by a shaft-torque limit, ended in the safe state.
"""

from importlib import resources
from pathlib import Path


def path(name: str) -> Path:
    """The installed path of a sample recording, e.g. path("engagements-500rpm.mcap")."""
    return Path(str(resources.files(__name__).joinpath(name)))

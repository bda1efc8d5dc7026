"""World models behind one protocol: learned models and exact ("oracle") models of classic tasks."""

from recede.models._function import FunctionModel
from recede.models._protocol import State, WorldModel
from recede.models.oracles import (
    CartPoleModel,
    LinearQuadratic,
    MountainCarContinuousModel,
    PendulumModel,
    RiccatiSolution,
    oracle_for,
    oracle_names,
)

__all__ = ["WorldModel", "State", "FunctionModel"]
__all__ += [
    "PendulumModel",
    "MountainCarContinuousModel",
    "CartPoleModel",
    "LinearQuadratic",
    "RiccatiSolution",
    "oracle_for",
    "oracle_names",
]

from recede.models._ensemble import (  # noqa: E402
    PROPAGATIONS,
    EnsembleModel,
    FitReport,
    ObservationReward,
    known_reward,
)

__all__ += ["EnsembleModel", "FitReport", "ObservationReward", "known_reward", "PROPAGATIONS"]

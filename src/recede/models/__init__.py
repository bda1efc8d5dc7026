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

from recede.models._tdmpc2 import TDMPC2_SIZES, TDMPC2Model, TDMPC2ModelConfig, TDMPC2TaskModel  # noqa: E402
from recede.models._tdmpc2_layers import QEnsemble, SimNorm, TwoHot, symexp, symlog  # noqa: E402

__all__ += ["TDMPC2Model", "TDMPC2ModelConfig", "TDMPC2TaskModel", "TDMPC2_SIZES",
            "SimNorm", "QEnsemble", "TwoHot", "symlog", "symexp"]

from recede.models._muzero import (  # noqa: E402
    MuZeroNet,
    MuZeroNetConfig,
    h_inverse,
    h_transform,
    scalar_to_support,
    support_to_scalar,
)

__all__ += ["MuZeroNet", "MuZeroNetConfig", "h_transform", "h_inverse", "scalar_to_support", "support_to_scalar"]

from recede.models._conv import postprocess, preprocess  # noqa: E402
from recede.models._rssm import (  # noqa: E402
    RSSM,
    RSSM_SIZES,
    RSSMConfig,
    RSSMLoss,
    RSSMState,
    gaussian_kl,
    rssm_optimizer,
)

__all__ += ["RSSM", "RSSMConfig", "RSSMState", "RSSMLoss", "RSSM_SIZES", "gaussian_kl", "rssm_optimizer",
            "preprocess", "postprocess"]

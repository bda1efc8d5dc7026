"""PlaNet (Hafner et al. 2019) as a recipe: settings and presets (``_config``), the agent and its data loop
(``_agent``), its picture of real, reconstructed and imagined frames (``_video``), the trust horizon
(``_trust``), and Dreamer's amortised actor on the same RSSM, for comparison with planning (``_actor``)."""

from recede.algos.planet._actor import LatentActorCritic, lambda_returns, posterior_starts
from recede.algos.planet._agent import PlaNet
from recede.algos.planet._config import PLANET_PRESETS, PlaNetConfig, planet_env, planet_planner, planet_preset
from recede.algos.planet._trust import trust_horizon
from recede.algos.planet._video import open_loop, triptych_frames, triptych_strip

__all__ = ["PlaNet", "PlaNetConfig", "planet_preset", "PLANET_PRESETS", "planet_planner", "planet_env",
           "open_loop", "triptych_frames", "triptych_strip", "trust_horizon", "LatentActorCritic", "lambda_returns",
           "posterior_starts"]

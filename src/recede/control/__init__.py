"""The receding-horizon controller (MPC)."""

from recede.control._mpc import MPC, MPCResult

__all__ = ["MPC", "MPCResult"]

"""The simulator: observation of the target, noise, and the batch servo loop."""

from omniservo.sim.simulator import STOP_REASONS, SimResult, SimSettings, run

__all__ = ["STOP_REASONS", "SimResult", "SimSettings", "run"]

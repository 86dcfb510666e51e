"""omniservo: visual servoing with any camera that sees viewing rays."""

from omniservo.cameras.generalised import GeneralisedCamera
from omniservo.cameras.rig import CameraRig
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError, ScenarioError, SetupError
from omniservo.runner import simulate
from omniservo.scenarios.loader import load_scenario
from omniservo.servo import Servo, ServoOutput
from omniservo.sim.simulator import SimResult

__version__ = "0.1.0"
__all__ = [
    "CameraRig",
    "GeneralisedCamera",
    "OmniservoError",
    "ScenarioError",
    "Servo",
    "ServoOutput",
    "SetupError",
    "SimResult",
    "UnifiedCamera",
    "__version__",
    "load_scenario",
    "simulate",
]

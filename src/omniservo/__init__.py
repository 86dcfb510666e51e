"""omniservo: visual servoing with any camera that sees viewing rays."""

from omniservo import _launch

_launch.guard()  # first: importing the rest takes seconds, in which a signal must not go unsaid

from omniservo import _cache

# Before any module below defines a compiled kernel: Numba picks a kernel's cache folder when
# its decorator runs (see omniservo._cache).
_cache.configure_kernel_cache()

from omniservo.cameras.generalised import GeneralisedCamera
from omniservo.cameras.rig import CameraRig
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError, ScenarioError, SetupError
from omniservo.runner import build_sensor, simulate
from omniservo.scenarios.loader import load_scenario
from omniservo.servo import Servo, ServoOutput
from omniservo.sim.outcomes import Outcomes
from omniservo.sim.simulator import SimResult
from omniservo.sweeps.api import load_sweep, sweep

__version__ = "0.1.0"
__all__ = [
    "CameraRig",
    "GeneralisedCamera",
    "OmniservoError",
    "Outcomes",
    "ScenarioError",
    "Servo",
    "ServoOutput",
    "SetupError",
    "SimResult",
    "UnifiedCamera",
    "__version__",
    "build_sensor",
    "load_scenario",
    "load_sweep",
    "simulate",
    "sweep",
]

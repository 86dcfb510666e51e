"""ROS 2 messages: their stamps, and the message types through ``rosbags``, imported on demand.

A ROS 2 stamp (``builtin_interfaces/msg/Time``) is whole seconds and nanoseconds: it is kept
as such (:class:`Stamp`), never as a float, so that a stamp read from a bag is written back
to the nanosecond (a float of seconds since 1970 resolves only about 0.2 µs).

The message definitions (``sensor_msgs/msg/Image``, ``geometry_msgs/msg/TwistStamped``, …)
and their CDR serialisation come from ``rosbags`` (pure Python, no ROS installation), which
is an optional dependency: ``pip install 'omniservo[ros]'``. Importing this module needs
nothing beyond NumPy; :func:`typestore` imports ``rosbags`` and says which extra to install
when it is missing.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, NamedTuple

from omniservo.errors import OmniservoError

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

ROS_EXTRA = "pip install 'omniservo[ros]'"
"""How to install what reading and writing ROS 2 bags needs."""


class RosExtraError(OmniservoError, ImportError):
    """``rosbags`` (or ``mcap``) is not installed; the message names the extra to install."""


def missing_extra(what: str, module: str) -> RosExtraError:
    """The error for ``what`` (e.g. ``"--bag"``) needing the missing package ``module``."""
    return RosExtraError(f"{what}: needs the Python package {module!r}, not installed ({ROS_EXTRA})")


@functools.cache
def typestore() -> Typestore:
    """The ROS 2 message types (rosbags' store of ROS 2 Jazzy: ``sensor_msgs``,
    ``geometry_msgs``, ``std_msgs``, ``builtin_interfaces``, whose definitions of the types
    used here are the same in every ROS 2 distribution since Foxy). Raises
    :class:`RosExtraError` when ``rosbags`` is not installed."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise missing_extra("ROS 2 bags", "rosbags") from None
    return get_typestore(Stores.ROS2_JAZZY)


class Stamp(NamedTuple):
    """A ROS 2 time: ``sec`` whole seconds and ``nanosec`` in ``[0, 10⁹)``."""

    sec: int
    nanosec: int

    @classmethod
    def from_ns(cls, ns: int) -> Stamp:
        """The stamp of ``ns`` nanoseconds."""
        sec, nanosec = divmod(int(ns), 1_000_000_000)
        return cls(sec, nanosec)

    @classmethod
    def from_seconds(cls, seconds: float) -> Stamp:
        """The stamp nearest to ``seconds`` (finite), to the nanosecond."""
        if not math.isfinite(seconds):
            raise OmniservoError(f"stamp: expected a finite time in seconds, got {seconds!r}")
        return cls.from_ns(round(seconds * 1e9))

    @property
    def ns(self) -> int:
        """The stamp in nanoseconds."""
        return self.sec * 1_000_000_000 + self.nanosec

    def text(self) -> str:
        """The stamp as exact decimal seconds, ``"12.000000040"``."""
        if self.sec < 0:
            whole, frac = divmod(-self.ns, 1_000_000_000)
            return f"-{whole}.{frac:09d}"
        return f"{self.sec}.{self.nanosec:09d}"

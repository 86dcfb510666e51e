"""Scenario files: schema, built-in scenarios, loading and building the objects of a run."""

from omniservo.scenarios.loader import builtin_names, load_scenario, to_toml
from omniservo.scenarios.schema import Scenario

__all__ = ["Scenario", "builtin_names", "load_scenario", "to_toml"]

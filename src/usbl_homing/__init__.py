"""usbl-homing: sensor-based homing of underactuated AUVs with a USBL array.

The public API: ``load_scenario`` and ``simulate`` (a run, as a ``Trajectory``),
``run_campaign`` (many seeded runs), and ``HomingController`` / ``Measurement`` /
``CurrentObserver`` for a user's own loop. Imported lazily, so that ``import usbl_homing``
stays cheap."""

__all__ = ["load_scenario", "simulate", "Trajectory", "run_campaign", "HomingController",
           "Measurement", "CurrentObserver", "ScenarioError"]

from . import _moved

_moved.install()  # the modules' old import paths (before the folders) still work, with a warning

_WHERE = {"load_scenario": "scenario", "ScenarioError": "scenario", "simulate": "engine.runner",
          "Trajectory": "engine.runner", "run_campaign": "campaigns.campaign",
          "HomingController": "controller", "Measurement": "controller",
          "CurrentObserver": "controller"}


def __getattr__(name):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module 'usbl_homing' has no attribute {name!r}")

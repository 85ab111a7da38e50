"""Modules that moved when the package took its folder layout (0.2): the old import paths
still work, with a DeprecationWarning naming the new one (``import usbl_homing.runner`` is
``usbl_homing.engine.runner``). Installed by ``usbl_homing/__init__.py``."""

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

# old dotted name -> new dotted name (under usbl_homing)
MOVED = {
    'geometry': 'core.geometry',
    'rk4': 'core.rk4',
    'layouts': 'core.layouts',
    'vehicle': 'model.vehicle',
    'usbl': 'model.usbl',
    'plant_full': 'model.plant_full',
    'hull': 'model.hull',
    'sensors': 'sensing.sensors',
    'bounds': 'control.bounds',
    'homing': 'control.homing',
    'baselines': 'control.baselines',
    'autopilot': 'control.autopilot',
    'observer': 'control.observer',
    'navigation': 'control.navigation',
    'control_step': 'control.step',
    'simulation': 'engine.simulation',
    'lanes': 'engine.lanes',
    'runner': 'engine.runner',
    'output': 'io.output',
    'outdir': 'io.outdir',
    'plots': 'io.plots',
    'report': 'io.report',
    'interop': 'io.interop',
    'campaign': 'campaigns.campaign',
    'compare': 'campaigns.compare',
}


class _Alias(importlib.abc.Loader):
    def __init__(self, new):
        self.new = new

    def create_module(self, spec):
        return importlib.import_module(self.new)  # the same module object under both names

    def exec_module(self, module):
        pass


class MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if not fullname.startswith("usbl_homing."):
            return None
        old = fullname[len("usbl_homing."):]
        head = next((o for o in MOVED if old == o or old.startswith(o + ".")), None)
        if head is None:
            return None
        new = f"usbl_homing.{MOVED[head]}{old[len(head):]}"  # a moved package's modules too
        warnings.warn(f"{fullname} moved to {new}; import it from there (the old path goes "
                      "in a later version)", DeprecationWarning, stacklevel=2)
        return importlib.util.spec_from_loader(fullname, _Alias(new))


def install():
    if not any(isinstance(f, MovedFinder) for f in sys.meta_path):
        # first: an old name is never a file (the path finder would load a moved package's
        # modules a second time under the old name)
        sys.meta_path.insert(0, MovedFinder())

"""The exocosim project files of one FMU (models/, fmus/fmu_base.py), staged by
build_fmus.py as the package exocosim_<digest of their contents>; this file is
its __init__.py.

FMUs built from the same sources share this package in the host's interpreter,
imported from the resources of whichever FMU came first. A host may free that
FMU and delete its folder (fmpy's simulate_fmu does) while other FMUs still
have modules to import from the package, so each FMU puts its own copy first
(`prefer`) before it imports from the package, and again at every instantiation.
"""
import os
import sys


def prefer(resources: str) -> None:
    """Import this package's modules not loaded yet from the copy in `resources` (an FMU's
    resources folder); copies whose folder is gone are dropped from the search path."""
    for name, module in list(sys.modules.items()):
        if (name == __name__ or name.startswith(__name__ + ".")) and hasattr(module, "__path__"):
            own = os.path.join(resources, *name.split("."))
            module.__path__[:] = [own] + [p for p in module.__path__ if p != own and os.path.isdir(p)]

"""The module paths of tether_jax 0.1 before the layered layout (`tether_jax.params`,
`tether_jax.simulation`, `tether_jax.sweep_store`, ...), kept importable for one release.

Importing one warns (`DeprecationWarning`) and gives a module that reads its names from
their new homes (docs/architecture.md lists where each concept lives now).  A path whose
content moved to one module is that module itself; one whose content was split reads each
name from the first of its new modules that has it.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

PACKAGE = "tether_jax"
# old module name -> the modules its names live in now (first match wins)
ALIASES: dict[str, tuple[str, ...]] = {
    "params": ("model._params", "model._validate"),
    "options": ("model._options",),
    "control": ("model._control",),
    "environment": ("model._environment",),
    "dynamics": ("model._equations", "model._linalg", "model._state"),
    "system": (
        "model._system",
        "model._state",
        "model._dispatch",
        "model._outputs",
        "model._control",
        "model._full",
    ),
    "fast_mode": ("model._quasi_static",),
    "simulation": (
        "solve._simulate",
        "solve._status",
        "solve._schema",
        "solve._solvers",
        "solve._events",
        "model._outputs",
    ),
    "monitor": ("solve._monitor", "solve._diffrax_compat"),
    "store": ("io",),
    "report": ("reports.reproduction",),
    "sweep_store": ("sweep.store",),
    "sweep_cluster": ("sweep.cluster",),
    "sweep_report": ("sweep.report",),
    "sweep_cli": ("cli._sweep",),
    "tune_cli": ("cli._tune", "reports.tuning_doc"),
}
# public modules that moved into `model`: their old paths stay importable without a warning
# (`tether_jax.linear` is also the top-level attribute `tj.linear`)
MOVED_PUBLIC = {
    "linear": ("model.linear",),
    "schedules": ("model.schedules",),
    "measurements": ("model.measurements",),
    "scenarios": ("model.scenarios",),
}
# private names of the old modules that are public (renamed) in the new ones
RENAMED = {"_is_concrete": "is_concrete", "_GAIN_NAMES": "GAIN_NAMES"}


class _Alias(types.ModuleType):
    """A deprecated module whose names are read from the modules that hold them now."""

    def __init__(self, name: str, targets: tuple[str, ...]):
        super().__init__(name, f"Deprecated: use {', '.join(targets)} (docs/architecture.md)")
        self.__targets = tuple(f"{PACKAGE}.{t}" for t in targets)

    def __getattr__(self, attr: str):
        attr = RENAMED.get(attr, attr)
        for target in self.__targets:
            module = importlib.import_module(target)
            if hasattr(module, attr):
                return getattr(module, attr)
        raise AttributeError(f"module {self.__name__!r} has no attribute {attr!r}")

    def __dir__(self):
        names = set()
        for target in self.__targets:
            names |= set(dir(importlib.import_module(target)))
        return sorted(names)


class _Finder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds the deprecated paths (and nothing else)."""

    def find_spec(self, fullname, path=None, target=None):
        old = fullname.removeprefix(f"{PACKAGE}.")
        if fullname.startswith(f"{PACKAGE}.") and (old in ALIASES or old in MOVED_PUBLIC):
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        old = spec.name.removeprefix(f"{PACKAGE}.")
        if old in MOVED_PUBLIC:
            return importlib.import_module(f"{PACKAGE}.{MOVED_PUBLIC[old][0]}")
        targets = ALIASES[old]
        new = ", ".join(f"{PACKAGE}.{t}" for t in targets)
        warnings.warn(
            f"{spec.name} is deprecated since tether_jax 0.2: its names are in {new} "
            f"(docs/architecture.md); import them from tether_jax or its subpackages",
            DeprecationWarning,
            stacklevel=4,
        )
        if len(targets) == 1:  # the module itself: one object under two names
            return importlib.import_module(f"{PACKAGE}.{targets[0]}")
        return _Alias(spec.name, targets)

    def exec_module(self, module):
        pass


def install() -> None:
    """Make the deprecated paths importable (once per process)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())


def alias(name: str):
    """The deprecated module `tether_jax.<name>` (for attribute access on the package)."""
    return importlib.import_module(f"{PACKAGE}.{name}")

"""A pytest plugin (``-p _isolation``) that blocks, for the whole run, every module of lmpcil
outside ``lmpcil.mpc`` (``lmpcil`` itself, the package root, stays importable: it imports
nothing eagerly) and the optional dependencies the layer must not need: cvxpy, cvxpylayers,
matplotlib and CommonRoad's vehicle models. ``test_import_isolation.py`` runs the layer's tests
(``tests/mpc``) under it; a test there that needs one of them is skipped, any other import of
them fails the run."""

from __future__ import annotations

import importlib.abc
import sys

BLOCKED_THIRD_PARTY = ("cvxpy", "cvxpylayers", "diffcp", "matplotlib", "vehiclemodels")


def blocked(name: str) -> bool:
    top = name.split(".")[0]
    if top in BLOCKED_THIRD_PARTY:
        return True
    if top != "lmpcil" or name == "lmpcil":
        return False
    return not (name == "lmpcil.mpc" or name.startswith("lmpcil.mpc."))


class _Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if blocked(fullname):
            raise ModuleNotFoundError(f"{fullname} is blocked by the isolation test", name=fullname)
        return None


def _install() -> None:
    for name in list(sys.modules):
        if blocked(name):
            del sys.modules[name]
    sys.meta_path.insert(0, _Blocker())


_install()

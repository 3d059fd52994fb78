"""Register TPACC-OnRamp-v0 on `import tpacc_gym` without importing gymnasium there.

`import tpacc_gym.core` must not pull in gymnasium (STYLE.md), yet `import tpacc_gym` must make
`gym.make("TPACC-OnRamp-v0")` work. So: if gymnasium is already imported, register now; else
register right after gymnasium's own import finishes, through a one-shot import hook.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys


def _register() -> None:
    from tpacc_gym.envs.registration import register

    register()


class _Loader(importlib.abc.Loader):
    """Runs gymnasium's own loader, then registers the env."""

    def __init__(self, inner):
        self.inner = inner

    def create_module(self, spec):
        return self.inner.create_module(spec)

    def exec_module(self, module):
        self.inner.exec_module(module)
        _register()


class _Finder(importlib.abc.MetaPathFinder):
    """Finds gymnasium the usual way and wraps its loader; removes itself after one use."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            spec.loader = _Loader(spec.loader)
        return spec


def install() -> None:
    """Register now if gymnasium is loaded, else once it is imported (idempotent)."""
    if "gymnasium" in sys.modules:
        _register()
    elif not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())

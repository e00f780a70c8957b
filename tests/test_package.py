"""The package face: public names resolve, and the core imports with numpy, scipy and osqp alone."""

import subprocess
import sys

import gnnmpc_lite

BLOCKER = r"""
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {'mujoco', 'serial', 'matplotlib', 'dynamixel_sdk'}:
            raise ImportError(f'{name} is blocked: not installed on a core-only machine')
sys.meta_path.insert(0, Block())
import numpy as np
import gnnmpc_lite as gl
m = gl.GNNDynamics.init(gl.chain(3), 2, 0.01)
lin = m.linearize(np.zeros((2, 3, 6)), np.zeros((2, 2)))
print('ok', lin.A_self.shape)
"""


def test_every_public_name_resolves():
    for name in gnnmpc_lite.__all__:
        assert getattr(gnnmpc_lite, name) is not None, name


def test_core_import_needs_no_optional_dependency():
    out = subprocess.run([sys.executable, "-c", BLOCKER], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok (2, 3, 6, 6)"


def test_every_module_imports_as_a_module_and_no_function_shadows_one():
    import importlib
    import pkgutil
    import types

    names = [m.name for m in pkgutil.walk_packages(gnnmpc_lite.__path__, "gnnmpc_lite.")]
    assert {"gnnmpc_lite.condensing", "gnnmpc_lite.oracles.dense", "gnnmpc_lite.oracles.sparse"} <= set(names)
    for name in names:
        mod = importlib.import_module(name)
        assert isinstance(mod, types.ModuleType), name
        parent, _, leaf = name.rpartition(".")
        attr = getattr(importlib.import_module(parent), leaf)
        assert attr is mod, f"{parent}.{leaf} is {type(attr).__name__}, not the module {name}"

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


def test_a_runtime_warning_raised_in_package_code_fails_the_test_run(tmp_path):
    """pyproject's filterwarnings: numpy's overflow inside gnnmpc_lite code is an error; the same overflow in a
    test's own code stays a warning (the filter names the package, it does not silence or escalate everything)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    (tmp_path / "test_warned.py").write_text(
        "import numpy as np\n"
        "from gnnmpc_lite.baselines.poly import poly_features\n\n"
        "def test_inside_the_package():\n"
        "    poly_features(np.array([1e300]), np.array([[2]]))  # (1e300)^2 overflows in poly.py\n\n"
        "def test_outside_the_package():\n"
        "    assert np.isinf(np.array([1e300]) ** 2)\n")
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-c",
                          str(root / "pyproject.toml"), "--rootdir", str(tmp_path), str(tmp_path / "test_warned.py")],
                         capture_output=True, text=True, cwd=tmp_path, timeout=120,
                         env={**__import__("os").environ, "PYTHONPATH": str(root)})
    assert run.returncode == 1, run.stdout + run.stderr
    assert "1 failed, 1 passed" in run.stdout and "RuntimeWarning: overflow" in run.stdout, run.stdout
    assert "test_inside_the_package" in run.stdout.split("short test summary")[-1]

"""No side effects at import: every library module imports in a fresh interpreter without pulling in pyplot,
onnxruntime or open3d (those load lazily, where they are used) and without writing under HOME."""
from __future__ import annotations

import os
import pkgutil
import subprocess
import sys

import keyshot_torch
from conftest import PROJECT_ROOT

HEAVY = ("matplotlib.pyplot", "onnxruntime", "open3d", "lightning", "evo", "scenedetect", "pycolmap")


def test_importing_every_module_is_side_effect_free(tmp_path):
    modules = sorted(m.name for m in pkgutil.walk_packages(keyshot_torch.__path__, "keyshot_torch.")
                     if not m.name.endswith("__main__"))
    assert "keyshot_torch.synth.render" in modules and len(modules) > 40
    code = ("import importlib, sys\n"
            f"for name in {modules!r}:\n    importlib.import_module(name)\n"
            f"print([m for m in {HEAVY!r} if m in sys.modules])\n")
    home = tmp_path / "home"
    home.mkdir()
    env = dict(os.environ, HOME=str(home), MPLCONFIGDIR=str(home / "mpl"))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                            cwd=PROJECT_ROOT, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
    assert list(home.iterdir()) == []

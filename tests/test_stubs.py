"""The type stub of the compiled extension (python/tacdex_core/__init__.pyi, with the
package's py.typed marker) agrees with the module: mypy's stubtest imports tacdex_core and
checks every public name both ways (in the module and not the stub, or the reverse), every
class member, properties as properties, and each function's and method's parameters
(names, kinds, defaults) against the signatures pyo3 gives the compiled objects."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import tacdex_core

PACKAGE = Path(tacdex_core.__file__).parent


def test_the_stub_ships_with_the_package():
    # maturin puts every file of python/tacdex_core (its python-source) into the wheel.
    assert (PACKAGE / "__init__.pyi").is_file() and (PACKAGE / "py.typed").is_file()


def test_the_stub_matches_the_extension(request):
    # A persistent cache: mypy's first look at numpy's stubs takes most of the time.
    cache = request.config.cache.mkdir("mypy")
    # --ignore-disjoint-bases: every class is @final in the stub, which already says that
    # none can be subclassed (stubtest would also want typing_extensions' @disjoint_base).
    result = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "tacdex_core", "--concise", "--ignore-disjoint-bases"],
        env={**os.environ, "MYPY_CACHE_DIR": str(cache)},
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert result.returncode == 0, f"the stub and the extension disagree:\n{result.stdout}{result.stderr}"

"""The package as it ships: the sdist carries the Cython sources that setup.py compiles."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_sdist_carries_the_compiled_modules_sources(tmp_path):
    # (a copy without built modules, generated C or egg-info, so that the checkout is not written)
    tree = tmp_path / "repo"
    tree.mkdir()
    for name in ("setup.py", "pyproject.toml", "README.md", "MANIFEST.in"):
        shutil.copy(REPO / name, tree / name)
    shutil.copytree(REPO / "src", tree / "src",
                    ignore=shutil.ignore_patterns("*.so", "*.c", "__pycache__", "*.egg-info"))
    out = subprocess.run([sys.executable, "setup.py", "-q", "sdist", "-d", str(tmp_path / "dist")], cwd=tree,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    with tarfile.open(next((tmp_path / "dist").glob("*.tar.gz"))) as tar:
        names = tar.getnames()
    pyx = sorted(p.relative_to(REPO).as_posix() for p in (REPO / "src").rglob("*.pyx"))
    assert {"src/bimodal/_peel.pyx", "src/bimodal/strategies/_bush.pyx"} <= set(pyx)
    missing = [p for p in pyx if not any(n.endswith("/" + p) for n in names)]
    assert not missing, f"the sdist lacks {missing} (MANIFEST.in)"

"""Build hook: the checkout's git revision goes into the built package.

Everything else is in pyproject.toml. A recording names the software's version and git
revision (docs/recording-format.md); an installed copy (`pip install .`) is no checkout,
so the revision of the tree it was built from is written into it here, as
recordings/_revision.txt. Without git, or from an sdist, nothing is written and the
recording says "" (unknown).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


def _describe() -> str:
    try:
        top = subprocess.run(
            ["git", "-C", str(HERE), "rev-parse", "--show-toplevel"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
        if Path(top).resolve() != HERE:  # a tree inside another repository: not ours
            return ""
        return subprocess.run(
            ["git", "-C", str(HERE), "describe", "--always", "--dirty", "--abbrev=12"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return ""


class BuildPyWithRevision(build_py):
    """build_py, plus recordings/_revision.txt in the build."""

    def run(self) -> None:
        super().run()
        revision = _describe()
        if revision:
            target = Path(self.build_lib) / "recordings" / "_revision.txt"
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(revision + "\n", encoding="utf-8")


setup(cmdclass={"build_py": BuildPyWithRevision})

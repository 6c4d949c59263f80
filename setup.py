"""The wheel carries models/ and diagrams/ (top-level in the repository) as
package data: build_py copies them into icub_teleop/_data/ of the build, and
icub_teleop/paths.py reads them there when the package is installed. An
editable install reads them from the checkout and copies nothing."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

DATA_FOLDERS = ("models", "diagrams")


class build_py_with_data(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        root = Path(__file__).resolve().parent
        for name in DATA_FOLDERS:
            src = root / name
            if not src.is_dir():
                raise FileNotFoundError(f"{src}: the wheel needs the repository's {name}/")
            dst = Path(self.build_lib) / "icub_teleop" / "_data" / name
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.pyc", "__pycache__"))


setup(cmdclass={"build_py": build_py_with_data})

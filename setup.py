"""Build hook: ship the repo's top-level configs/ inside the wheel as ``simbridge/configs/``.

Why a hook and not a setuptools data mapping: the design card keeps configs/ at the top of the
repo, beside simbridge/ and offboard/, and a wheel can only carry files inside a package
(``importlib.resources`` finds nothing else). ``package-dir = {"simbridge.configs" = "configs"}``
would need every config folder listed as a package by hand (``packages.find`` does not see a
mapped directory) and changes how an editable install maps simbridge. Copying the YAML files
into the build tree at ``build_py`` time keeps the checkout as it is, adds nothing to maintain
when a config folder is added, and works the same from the sdist (MANIFEST.in grafts configs/)
as from a checkout. Editable installs skip the copy: there ``config_root()`` reads the repo's
configs/ directly. All metadata stays in pyproject.toml.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
CONFIGS = HERE / "configs"
PACKAGED = ("simbridge", "configs")  # where simbridge.model.config.config_root() looks


class BuildPyWithConfigs(build_py):
    """``build_py`` that also copies ``configs/**/*.yaml`` to ``<build_lib>/simbridge/configs``."""

    def run(self) -> None:
        super().run()
        if self.editable_mode:
            return
        if not CONFIGS.is_dir():
            raise FileNotFoundError(f"{CONFIGS}: the shipped configs are missing from the tree")
        dest = Path(self.build_lib).joinpath(*PACKAGED)
        if dest.exists():
            shutil.rmtree(dest)  # a config deleted in the tree must not survive in the wheel
        for src in sorted(CONFIGS.rglob("*.yaml")):
            out = dest / src.relative_to(CONFIGS)
            out.parent.mkdir(parents=True, exist_ok=True)
            self.copy_file(str(src), str(out), preserve_mode=False)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        out = super().get_outputs(include_bytecode)
        if not self.editable_mode and CONFIGS.is_dir():
            dest = Path(self.build_lib).joinpath(*PACKAGED)
            out += [str(dest / p.relative_to(CONFIGS)) for p in sorted(CONFIGS.rglob("*.yaml"))]
        return out


setup(cmdclass={"build_py": BuildPyWithConfigs})

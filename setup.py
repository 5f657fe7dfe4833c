"""Package layout that pyproject.toml cannot say by itself: the lab's code lies in the top-level
``app/`` folder but installs as ``orepack_lab`` (``app`` would collide with every other
project's ``app``). Everything else is in pyproject.toml."""

from setuptools import find_packages, setup

LAB = "orepack_lab"
lab = [LAB + p[len("app") :] for p in find_packages(include=["app", "app.*"])]

setup(
    packages=find_packages(include=["orepack", "orepack.*"]) + lab,
    package_dir={LAB: "app"},
)

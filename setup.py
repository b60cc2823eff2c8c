"""Only what pyproject.toml cannot say: the package list, found under tubenerf_flow/ plus the
repository's top-level stages/ installed as tubenerf_flow.stages (mapped in pyproject.toml)."""

from setuptools import find_namespace_packages, setup

setup(packages=[*find_namespace_packages(include=["tubenerf_flow", "tubenerf_flow.*"]), "tubenerf_flow.stages"])

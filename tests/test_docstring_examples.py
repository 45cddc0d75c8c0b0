"""The examples in docstrings run as tests (scikit-image's habit): every ``>>>`` line of every
module in the project's packages is executed by :mod:`doctest` and must print what it shows."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import numpy as np
import pytest

PACKAGES = ("control", "robots", "calibration", "vision", "recordings", "flocklab")


def _modules() -> list[str]:
    names = []
    for package in PACKAGES:
        names.append(package)
        module = importlib.import_module(package)
        for info in pkgutil.walk_packages(module.__path__, prefix=f"{package}."):
            if info.name.endswith("__main__"):
                continue  # running it would run the command line
            names.append(info.name)
    return names


MODULES = _modules()


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name: str) -> None:
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in finder.find(module, globs={"np": np}):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} docstring examples in {name} failed"


@pytest.mark.parametrize("package", PACKAGES[:-1])
def test_each_package_face_has_a_running_example(package: str) -> None:
    """Each package's ``__init__`` says what is public (``__all__``) and shows it in use."""
    module = importlib.import_module(package)
    assert getattr(module, "__all__", None), f"{package}/__init__.py has no __all__"
    for name in module.__all__:
        assert hasattr(module, name), f"{package}.__all__ names {name!r}, which it does not define"
    examples = doctest.DocTestFinder().find(module, module.__name__)
    assert any(t.examples for t in examples if t.name == package), (
        f"{package}/__init__.py has no docstring example"
    )

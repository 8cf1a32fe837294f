"""Repository-wide pytest configuration.

``python -m pytest`` runs everything, the tutorial notebooks included (tests/test_notebooks.py:
each notebook is prepared with its tiny configuration by papermill and executed under nbval
``--nbval-lax``, so that errors and the golden cells tagged ``nbval-check-output`` fail the suite).

Tests that train a model (or time its training steps) are marked ``slow``, and so is every
notebook test (marked ``notebooks``): ``python -m pytest -m "not slow"`` runs the fast part
alone. ``--no-notebooks`` skips the notebooks only.
"""

import pytest


def pytest_addoption(parser):
    parser.addoption(
        "--no-notebooks",
        action="store_true",
        default=False,
        help="skip the tutorial notebooks (tests/test_notebooks.py marked 'notebooks')",
    )


def pytest_configure(config):
    config.addinivalue_line("markers", "notebooks: runs a tutorial notebook under nbval (minutes; also slow)")


def pytest_collection_modifyitems(config, items):
    skip = pytest.mark.skip(reason="--no-notebooks given")
    for item in items:
        if "notebooks" in item.keywords:
            item.add_marker(pytest.mark.slow)  # running a notebook is slow by any measure
            if config.getoption("--no-notebooks"):
                item.add_marker(skip)

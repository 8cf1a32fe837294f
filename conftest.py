"""Repository-wide pytest configuration.

``python -m pytest`` also runs the tutorial notebooks (tests/test_notebooks.py: each notebook is
prepared with its tiny configuration by papermill and executed under nbval ``--nbval-lax``, so
that errors and the golden cells tagged ``nbval-check-output`` fail the suite). They take a few
minutes; ``--no-notebooks`` skips them.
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
    config.addinivalue_line("markers", "notebooks: runs a tutorial notebook under nbval (minutes)")


def pytest_collection_modifyitems(config, items):
    if not config.getoption("--no-notebooks"):
        return
    skip = pytest.mark.skip(reason="--no-notebooks given")
    for item in items:
        if "notebooks" in item.keywords:
            item.add_marker(skip)

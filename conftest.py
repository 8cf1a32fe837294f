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


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for a module's tests (``pytestmark = pytest.mark.usefixtures("one_thread")``).

    On small tensors intra-op threading costs more than it gains (batch norm on 2 threads took
    ~10 ms a call against ~20 us on one), which would make registration tests ten times slower.
    """
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)

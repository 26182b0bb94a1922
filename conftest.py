"""Repository-wide pytest setup: docstring examples run as tests (``--doctest-modules``).

An example marked ``# doctest: +SLOW`` (seconds of training or rollouts) runs only with the slow
tests (``make test-slow``), like the tests marked ``@pytest.mark.slow``.
"""

import doctest

import pytest

SLOW = doctest.register_optionflag("SLOW")


def pytest_collection_modifyitems(items):
    for item in items:
        test = getattr(item, "dtest", None)  # a DoctestItem
        if test is not None and any(example.options.get(SLOW) for example in test.examples):
            item.add_marker(pytest.mark.slow)

import os

import jax


os.environ.setdefault("MPLBACKEND", "Agg")
jax.config.update("jax_enable_x64", True)


# The longest files first: with `-n auto --dist loadfile` each file runs on one
# worker, and starting the long ones first keeps a worker from idling at the end.
_LONGEST_FIRST = ("test_notebooks.py", "test_simulate.py", "test_tuning.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))

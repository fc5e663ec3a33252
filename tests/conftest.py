"""Session fixtures live in harness.py (importable by tests as `harness`)."""
from harness import browser, bus_env, cfg, docstore, logdir, page, router, stack_env, start  # noqa: F401  (pytest fixtures)


import pytest  # noqa: E402


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Expose each phase's report on the test item (rep_setup, rep_call), for fixtures that
    add diagnostics when a test failed."""
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)

"""tests/conftest.py's RUN_FIRST (the longest tests first) names tests that exist."""

import re
from pathlib import Path

from conftest import RUN_FIRST

TESTS = Path(__file__).resolve().parent


def test_every_run_first_entry_names_a_test():
    """Each entry is the start of an existing test's id (a renamed test would silently drop
    out of the order)."""
    for entry in RUN_FIRST:
        path, name = entry.split("::")
        functions = re.findall(r"^def (test_\w+)", (TESTS / path).read_text(), flags=re.M)
        assert any(f.startswith(name) for f in functions), entry

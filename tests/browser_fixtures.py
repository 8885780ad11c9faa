"""The browser for the browser tests: Debian's chromium through playwright, one per module.

Importing this skips the importing module where no browser is installed, except under .ci/run
(DREAMER_BROWSER_TESTS=required), where a missing browser fails instead.
"""

from __future__ import annotations

import os
import shutil

import pytest

if os.environ.get("DREAMER_BROWSER_TESTS") != "required":
    pytest.importorskip("playwright")
    if shutil.which("chromium") is None and not os.path.exists("/usr/bin/chromium"):
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)", allow_module_level=True)

from workstation.browser_driver import chromium


@pytest.fixture(scope="module")
def browser():
    """A headless chromium (playwright Browser)."""
    with chromium() as b:
        yield b

"""The second half of the notebooks in a real browser (the first is in test_notebooks.py):
a file of its own, so that the other test worker runs these.

Cost: about 180 s on one test worker."""

import pytest

from tests.notebooks.test_notebooks import SECOND_HALF, open_in_browser


@pytest.mark.slow
@pytest.mark.parametrize("notebook", SECOND_HALF, ids=lambda p: p.name)
def test_notebook_in_a_real_browser(notebook, tmp_path):
    """Served by ``marimo run`` and opened in Chromium (``open_in_browser``)."""
    open_in_browser(notebook, tmp_path)

"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_examples():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs(index):
    namespace: dict = {}
    exec(compile(BLOCKS[index], f"README.md example {index}", "exec"), namespace)
    if "mean" in namespace:  # the streaming example: its running mean is near the exact 0
        assert namespace["mean"].abs().max() < 2.0
    if "result" in namespace:  # PSSMLT in the furnace: radiance 1 (up to 1 − 0.5^17)
        assert abs(namespace["result"].image.mean().item() - 1) < 0.03

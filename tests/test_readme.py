"""The README's Python example runs as printed (at small sizes), so a newcomer's first try works."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # the long tier: end-to-end (make test-long)

ROOT = Path(__file__).resolve().parents[1]
#: The sizes of the example scaled down for the test (what is replaced must be there).
SMALL = {
    "t_final=5.0": "t_final=0.2",
    "n=1024": "n=8",
    "n=64": "n=4",
}


def test_readme_python_example_runs(tmp_path):
    text = (ROOT / "README.md").read_text()
    code = re.search(r"## In Python\n\n```python\n(.*?)```", text, re.S).group(1)
    assert len(code.strip().splitlines()) <= 15, "the README promises a 15-line example"
    for big, small in SMALL.items():
        pattern = r"(?<![\w.])" + re.escape(big)  # n=64, not the end of n_train=64
        assert re.search(pattern, code), big
        code = re.sub(pattern, small, code)
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=tmp_path
    )  # in a folder of its own: the example writes runs/arm where it is run
    assert r.returncode == 0, r.stderr[-3000:]
    assert "rlv-case2" in r.stdout and "wilson95" in r.stdout

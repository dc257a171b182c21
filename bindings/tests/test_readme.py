"""The README's notebook example runs as written, on a generated campaign of six holds."""

import os
import re
import subprocess
import sys

from conftest import ROOT
from test_cluster import HOLDS, record_hold


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- readme-example -->\n```python\n(.*?)\n```", text, re.S)
    assert m, "README.md: the example after <!-- readme-example --> is missing"
    return m.group(1)


def test_the_readme_example_runs(tmp_path):
    campaign = tmp_path / "campaign"
    campaign.mkdir()
    # The stage "full" at both intake pressures and 70 C: two lines of three speeds.
    for k, hold in enumerate(HOLDS[:6]):
        record_hold(campaign, k, hold)
    script = tmp_path / "example.py"
    script.write_text(readme_example())
    p = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
                       env={**os.environ, "MPLBACKEND": "Agg"})
    assert p.returncode == 0, p.stderr
    print(p.stdout)
    assert "shape: (6, 6)" in p.stdout, p.stdout
    png = tmp_path / "friction-map.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

"""The type stubs match the module: mypy's stubtest compares every name and signature of the
installed package with its stubs and type hints."""

import subprocess
import sys


def test_the_stubs_match_the_module(tmp_path):
    config = tmp_path / "mypy.ini"
    # pyarrow and numpy ship without complete stubs; they are not what is checked here.
    config.write_text("[mypy]\nignore_missing_imports = True\n")
    p = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "--mypy-config-file", str(config), "frictiond"],
        capture_output=True, text=True, cwd=tmp_path,
    )
    assert p.returncode == 0, p.stdout + p.stderr

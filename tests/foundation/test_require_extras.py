"""`make test` (KNEEPIPE_REQUIRE_EXTRAS=1) fails a test that a missing optional extra would skip."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"


def _pytest(folder: Path, require: bool) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "KNEEPIPE_REQUIRE_EXTRAS"}
    if require:
        env["KNEEPIPE_REQUIRE_EXTRAS"] = "1"
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
         "--continue-on-collection-errors", str(folder)],
        capture_output=True, text=True, env=env, cwd=folder,
    )


def test_a_missing_extra_skips_for_a_user_and_fails_under_make_test(tmp_path: Path) -> None:
    shutil.copy(CONFTEST, tmp_path / "conftest.py")
    (tmp_path / "test_in_a_test.py").write_text(
        "import pytest\n\ndef test_a():\n    pytest.importorskip('no_such_extra_xyz')\n"
    )
    (tmp_path / "test_at_import.py").write_text(
        "import pytest\n\npytest.importorskip('no_such_extra_xyz')\n\ndef test_b():\n    pass\n"
    )
    (tmp_path / "test_other_skip.py").write_text(
        "import pytest\n\ndef test_c():\n    pytest.skip('../shared is not available')\n"
    )
    user = _pytest(tmp_path, require=False)
    assert user.returncode == 0 and "3 skipped" in user.stdout
    strict = _pytest(tmp_path, require=True)
    assert strict.returncode == 1
    assert "1 failed, 1 skipped, 1 error" in strict.stdout
    assert "every optional extra must be installed" in strict.stdout

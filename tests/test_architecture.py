"""The layer layout holds: no import circle, and docs/ARCHITECTURE.md names only files that exist.

The layer rules themselves (which layer may import which, who may import viser, pygame, socket)
are import-linter contracts in pyproject.toml, checked by `lint-imports` in the test command.
"""

import re
import sys

import numpy as np
import pytest
from conftest import ROOT

from nvmp.core import kinematics

sys.path.insert(0, str(ROOT / "scripts"))

from import_cycles import import_circles  # noqa: E402


@pytest.mark.parametrize("type_checking", [True, False], ids=["with type-checking imports", "runtime"])
def test_no_import_circle_in_nvmp(type_checking):
    assert import_circles("nvmp", type_checking=type_checking) == []


def test_architecture_names_only_files_that_exist():
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    names = set(re.findall(r"\b[\w/]+\.(?:py|toml|md)\b", text))
    assert names
    missing = []
    for name in sorted(names):
        if "/" in name:
            if not (ROOT / name).exists():
                missing.append(name)
        elif not (ROOT / name).exists() and not any(
            next((ROOT / folder).glob(f"**/{name}"), None)
            for folder in ("nvmp", "bench", "scripts", "tests", "docs", "rides")
        ):
            missing.append(name)
    assert missing == []


def test_the_model_assembly_mode_is_the_twist_jacobian_sign_at_neutral(platform):
    p = platform
    assert p.assembly_mode == np.sign(np.linalg.det(kinematics.twist_jacobian(p, p.neutral))) == -1.0

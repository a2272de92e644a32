"""The project's metadata says the same thing everywhere: the licence of pyproject.toml is
the LICENSE file's, the classifiers are PyPI's, CITATION.cff cites the paper the README
cites, and the version is the package's."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
import yaml

import hapticd

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
PAPER = ("On the Performance of Passivity-based Control of Haptic Displays Employing "
         "Levant's Differentiator for Velocity Estimation")


def test_license_file_matches_pyproject():
    assert PROJECT["license"] == "MIT"
    assert PROJECT["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text(encoding="utf-8").startswith("MIT License\n")


def test_classifiers_are_pypis():
    trove = pytest.importorskip("trove_classifiers")
    unknown = [c for c in PROJECT["classifiers"] if c not in trove.classifiers]
    assert not unknown
    assert "Operating System :: POSIX :: Linux" in PROJECT["classifiers"]
    low = PROJECT["requires-python"].removeprefix(">=")
    assert f"Programming Language :: Python :: {low}" in PROJECT["classifiers"]


def test_citation_cites_the_paper():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0"
    assert cff["version"] == hapticd.__version__
    assert cff["license"] == PROJECT["license"]
    paper = cff["preferred-citation"]
    assert paper["title"] == PAPER
    assert [a["family-names"] for a in paper["authors"]] == ["Chawda", "O'Malley"]
    assert paper["year"] == 2012
    readme = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())
    assert PAPER.replace("Employing ", "Employing ") in readme.replace("> ", "")


def test_changelog_names_this_version():
    assert f"## [{hapticd.__version__}]" in (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")

"""Repository basics: the licence pyproject names, a citation of sms and the paper, a changelog whose newest release
is the package's version, and a git tag per release."""
from __future__ import annotations

import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml

import sms

ROOT = Path(__file__).resolve().parents[1]
RELEASE = re.compile(r"^## (\d+\.\d+\.\d+) \((\d{4}-\d{2}-\d{2})\)$", re.M)


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _releases() -> list[str]:
    return RELEASE.findall((ROOT / "CHANGELOG.md").read_text())


def test_license_is_the_one_pyproject_names():
    text = (ROOT / "LICENSE").read_text()
    assert "Apache License" in text and "Version 2.0, January 2004" in text
    licence = _pyproject()["license"]
    assert (licence if isinstance(licence, str) else licence.get("text")) == "Apache-2.0"


def test_versions_agree_and_the_citation_cites_the_paper():
    version = _pyproject()["version"]
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert sms.__version__ == version == str(cff["version"])
    assert cff["license"] == "Apache-2.0"
    ids = [i["value"] for i in cff["preferred-citation"]["identifiers"]]
    assert "arXiv:2506.00071" in ids and cff["preferred-citation"]["year"] == 2025
    releases = _releases()
    assert releases, "CHANGELOG.md has no '## X.Y.Z (YYYY-MM-DD)' release heading"
    assert releases[0][0] == version, f"the newest release in CHANGELOG.md is {releases[0][0]}, the package {version}"
    text = (ROOT / "CHANGELOG.md").read_text()
    first = re.search(r"^## (.+)$", text, re.M).group(1)
    assert first == "Unreleased" or RELEASE.match(f"## {first}"), first  # nothing but Unreleased above a release


def test_every_release_has_its_tag():
    """``v<version>`` for each release of CHANGELOG.md, where the clone has its tags (a shallow CI clone may not)."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    tags = subprocess.run(["git", "tag", "--list", "v*"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    if not tags:
        pytest.skip("this clone has no tags (git fetch --tags)")
    missing = [f"v{v}" for v, _ in _releases() if f"v{v}" not in tags]
    assert not missing, f"releases without a tag: {missing}"


def test_readme_shows_what_is_learned_and_cites_the_paper():
    """The status box under the title names every zoo entry; the zoo table is the one ``sms.zoo list`` prints; the
    paper is cited with BibTeX; RESULTS.md names no issue numbers and no machine's paths."""
    from sms import zoo

    readme = (ROOT / "README.md").read_text()
    status = readme.split("\n## ", 1)[0]
    assert "**Status" in status
    for name in zoo.entry_names():
        assert f"`{name}`" in status, f"the README's status box does not name the zoo entry {name}"
    marker = "<!-- zoo table: python -m sms.zoo list markdown=true -->\n"
    table = readme.split(marker, 1)[1].split("\n\n", 1)[0].strip()
    assert table == zoo.format_table(markdown=True).strip(), "README's zoo table is stale: regenerate it"
    assert "@article{" in readme and "arXiv:2506.00071" in readme
    results = (ROOT / "RESULTS.md").read_text()
    assert not re.search(r"\bissues? #?\d+\b", results, re.I)
    assert not re.search(r"/tmp/|/work/|/home/|\.venv/lib", results)

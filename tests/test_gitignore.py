"""The files the README's and the docs' commands write into the working directory are ignored by git, so running
them in the checkout leaves no untracked output behind (shipped paths under data/ and docs/ are written on purpose
and stay tracked)."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OUTPUT = re.compile(r"--(?:out|plot|json|csv)\s+([\w.\-]+\.(?:npz|png|pdf|svg|json|csv))\b")


def _outputs() -> set:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    found = set()
    for page in pages:
        if "notebooks" in page.parts:  # rendered notebooks: their commands are the notebooks'
            continue
        found |= {name for name in OUTPUT.findall(page.read_text()) if not name.split(".")[0].isupper()}
    return found  # (FIG.png, FILE: placeholders)


def test_every_bare_output_of_a_documented_command_is_git_ignored_and_data_is_not():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    names = sorted(_outputs())
    assert {"track.png", "trunk_gnn.npz", "report.png"} <= set(names)  # the scan finds the README's and guides'
    run = subprocess.run(["git", "-C", str(ROOT), "check-ignore", "--no-index", *names], capture_output=True,
                         text=True)
    ignored = set(run.stdout.split())
    assert ignored == set(names), f"not in .gitignore: {sorted(set(names) - ignored)}"
    shipped = subprocess.run(["git", "-C", str(ROOT), "check-ignore", "--no-index", "data/trunk_gnn.npz",
                              "docs/figures/rti.png"], capture_output=True, text=True)
    assert shipped.stdout == ""

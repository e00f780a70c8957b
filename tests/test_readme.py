"""The README's Python example runs as printed, shortened to 1 s of tracking through the variable it shows."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_python_blocks() -> list[str]:
    """Every fenced ```python block of the README, in order."""
    return re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def test_the_readme_has_one_python_example_of_at_most_twelve_lines():
    blocks = readme_python_blocks()
    assert len(blocks) == 1, f"expected one ```python block in README.md, found {len(blocks)}"
    assert len(blocks[0].strip().splitlines()) <= 12


def test_the_readme_example_tracks_the_circle(capsys):
    code = readme_python_blocks()[0]
    # The example's duration is one assignment a reader can change; the test changes it to 1 s.
    short, n = re.subn(r"^seconds = [\d.]+", "seconds = 1.0", code, flags=re.M)
    assert n == 1, "the README example must set its duration in one line `seconds = ...`"
    namespace = {"__name__": "readme_example"}
    exec(compile(short, str(README), "exec"), namespace)
    summary = namespace["summary"]
    printed = capsys.readouterr().out
    # printed: one line of rounded figures with units (the summary's str), the dict itself for code
    assert re.fullmatch(r"mean error [\d.]+ mm, max error [\d.]+ mm; step median [\d.]+ ms, p95 [\d.]+ ms, "
                        r"max [\d.]+ ms; \d+ QP failures?\n", printed), printed
    # the shipped model on the trunk: no QP failure and within the tracking target (3 mm; 20 s give 0.54 mm)
    assert summary["qp_failures"] == 0, summary
    assert np.isfinite(summary["mean_error_mm"]) and summary["mean_error_mm"] < 3.0, summary
    assert summary["max_error_mm"] < 3.0, summary

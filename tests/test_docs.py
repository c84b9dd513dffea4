"""The README is the front door: short, and every guide in docs/ is reachable from it; no
relative link in the README or the guides points at nothing."""

import re
from pathlib import Path

ROOT = Path(__file__).parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _relative_links(path):
    for target in LINK.findall(path.read_text()):
        if not target.startswith(("http://", "https://", "#", "mailto:")):
            yield target.split("#")[0]


def test_the_readme_is_a_front_door_that_reaches_every_guide():
    readme = ROOT / "README.md"
    assert len(readme.read_text().splitlines()) <= 250
    linked = {(ROOT / t).resolve() for t in _relative_links(readme)}
    for guide in (ROOT / "docs").glob("*.md"):
        assert guide.resolve() in linked, f"{guide.name} is not linked from the README"


def test_every_relative_link_points_at_a_file():
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in _relative_links(page):
            assert (page.parent / target).exists(), f"{page.name}: broken link {target}"


def test_the_readmes_python_examples_run():
    """Every ```python block of the README runs as written."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.DOTALL)
    assert blocks
    for block in blocks:
        exec(compile(block, "README.md", "exec"), {})

"""The README is a front page and the docs/ pages hold the rest: every relative link and image in
README.md and docs/*.md resolves (the file, and the heading for a #fragment), every docs page is
linked from the README, and the README stays small and keeps the test command .ci/run extracts."""

import re
from pathlib import Path

import pytest
from conftest import ROOT

README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS]
MAX_README_BYTES = 8192
MARKER = "<!-- test-command -->"

FENCE = re.compile(r"^```.*?^```[ \t]*$", re.M | re.S)
CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1", re.S)
LINK = re.compile(r"(!?)\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t]*#*[ \t]*$", re.M)


def _prose(text: str) -> str:
    """The text without fenced blocks and code spans, where a bracket is not a link."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def _links(path: Path) -> list[tuple[bool, str]]:
    return [(bang == "!", target) for bang, target in LINK.findall(_prose(path.read_text(encoding="utf-8")))]


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link in a heading anchors by its text
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    anchors = set()
    for heading in HEADING.findall(FENCE.sub("", path.read_text(encoding="utf-8"))):
        slug = _slug(heading)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def _relative(target: str) -> bool:
    return not re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) and not target.startswith("//")


def test_slug_matches_github():
    assert _slug("The simulator (`nvmp serve`)") == "the-simulator-nvmp-serve"
    assert _slug("Mass properties: the `[dynamics]` table") == "mass-properties-the-dynamics-table"
    assert _slug("Bad packets, tests and the network bench") == "bad-packets-tests-and-the-network-bench"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_image_resolves(page: Path):
    links = _links(page)
    assert links or page != README, "the README links to no page"
    broken = []
    for is_image, target in links:
        if not _relative(target):
            continue
        file_part, _, fragment = target.partition("#")
        dest = (page.parent / file_part).resolve() if file_part else page
        if not dest.exists():
            broken.append(f"{target}: no file {dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}")
        elif is_image and not dest.is_file():
            broken.append(f"{target}: not a file")
        elif fragment and dest.suffix == ".md" and fragment not in _anchors(dest):
            broken.append(f"{target}: no heading #{fragment} in {dest.relative_to(ROOT)}")
    assert not broken, f"{page.relative_to(ROOT)}: " + "; ".join(broken)


def test_readme_is_a_front_page():
    size = len(README.read_bytes())
    assert size <= MAX_README_BYTES, f"README.md is {size} bytes, more than {MAX_README_BYTES}"
    assert (ROOT / "docs" / "images" / "nvmp.png").is_file()
    assert "](docs/images/nvmp.png)" in README.read_text(encoding="utf-8")


def test_readme_keeps_the_test_command_block():
    """The marker, then at once a fenced block with one command: what .ci/run extracts and runs."""
    lines = README.read_text(encoding="utf-8").splitlines()
    assert lines.count(MARKER) == 1, "exactly one test-command marker, on a line of its own"
    at = lines.index(MARKER)
    assert lines[at + 1].startswith("```"), "the fenced block must follow the marker directly"
    end = next(i for i in range(at + 2, len(lines)) if lines[i].startswith("```"))
    command = "\n".join(lines[at + 2 : end]).strip()
    assert command and "pytest" in command and "pip install -e '.[test]'" in command


def test_every_docs_page_is_linked_from_the_readme_and_has_a_title():
    linked = {
        (ROOT / target.partition("#")[0]).resolve()
        for _, target in _links(README)
        if _relative(target) and target.partition("#")[0]
    }
    for page in DOCS:
        assert page.resolve() in linked, f"README.md does not link {page.relative_to(ROOT)}"
        head = page.read_text(encoding="utf-8").split("\n\n", 2)
        assert head[0].startswith("# ") and "\n" not in head[0], f"{page.name}: no level-1 title first"
        assert len(head) > 1 and head[1].strip() and not head[1].startswith("#"), f"{page.name}: no summary"

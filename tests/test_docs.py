"""The documentation holds together: every relative link and `#anchor` in README.md and docs/**/*.md resolves (the
file exists; an anchor matches the GitHub slug of a heading in that file), links leave the repository only for the
paper's arXiv page and package registries, and the README stays short (under 250 lines). Takes about a second."""

import re
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
ALLOWED_HOSTS = {"arxiv.org", "pypi.org", "download.pytorch.org"}  # the paper, package registries
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^()\s]+)(?:\s+\"[^\"]*\")?\)")


def prose(text: str) -> str:
    """The text outside fenced code blocks and inline code spans (links and headings live there)."""
    text = re.sub(r"^```.*?^```[^\n]*$", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "``", text)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped (hyphens and underscores kept), spaces -> '-'."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip())  # a link's text
    text = text.lower().replace("`", "")
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = re.sub(r"^```.*?^```[^\n]*$", "", path.read_text(), flags=re.S | re.M)
    seen: dict[str, int] = {}
    out = set()
    for m in re.finditer(r"^#{1,6}\s+(.*?)\s*#*\s*$", text, flags=re.M):
        s = slug(m.group(1))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(path: Path) -> list[str]:
    return LINK.findall(prose(path.read_text()))


def test_the_pages_exist():
    names = {p.relative_to(ROOT).as_posix() for p in PAGES}
    for page in ("scripts", "table1", "rq2", "rq3", "rq4", "rq5", "algorithms", "reward-models", "environments"):
        assert f"docs/{page}.md" in names
    for page in ("victims", "speed", "reliability", "tutorial"):
        assert f"docs/{page}.md" in names
    assert any(n.startswith("docs/notes/") for n in names)


def test_the_readme_is_short():
    assert len((ROOT / "README.md").read_text().splitlines()) < 250


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_link_resolves(page):
    bad = []
    for target in links(page):
        url = urlparse(target)
        if url.scheme in ("http", "https"):
            if url.hostname not in ALLOWED_HOSTS:
                bad.append(f"{target}: links leave the repository only for arXiv and package registries")
            elif url.hostname == "arxiv.org" and url.path != "/abs/2510.10937":
                bad.append(f"{target}: the one arXiv page is the paper's")
            continue
        if url.scheme or target.startswith("//"):
            bad.append(f"{target}: not a relative link")
            continue
        dest = (page.parent / unquote(url.path)).resolve() if url.path else page
        if not dest.exists():
            bad.append(f"{target}: no such file {dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}")
            continue
        if not dest.is_relative_to(ROOT):
            bad.append(f"{target}: outside the repository")
            continue
        if url.fragment:
            if dest.suffix != ".md":
                bad.append(f"{target}: an anchor into a file that is not markdown")
            elif url.fragment not in anchors(dest):
                bad.append(f"{target}: no heading with the slug #{url.fragment} in {dest.relative_to(ROOT)}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_bare_outside_urls(page):
    for url in re.findall(r"https?://[^\s)>`\"']+", page.read_text()):
        assert urlparse(url).hostname in ALLOWED_HOSTS, url


def test_the_slug_rule():
    assert slug("Shipped victims (`envs/victims/*.pt`)") == "shipped-victims-envsvictimspt"
    assert (
        slug("RQ5: CAMP, noise-smoothed victims (the paper's Table 3)") == "rq5-camp-noise-smoothed-victims-the-papers-table-3"
    )
    assert slug("Driving victims (`highway_M.pt`, `intersection_S.pt`)") == "driving-victims-highway_mpt-intersection_spt"

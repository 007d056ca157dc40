"""The tree holds the product, not one machine's or one day's notebook.

- No absolute path of a machine (a cache or checkout under the root's or a user's home) in any
  tracked text file: such a path works on one machine only.
- No date, time of day or commit hash in the README or docs/ (CHANGELOG.md is where history
  goes); no date in the package's docstrings and the crates' docs.
- The README stays short and starts with exactly two commands.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Built from pieces so that this file does not match itself.
_SLASH = "/"
MACHINE_PATH = re.compile(
    r"(?<![\w.~-])" + _SLASH + r"(?:work|root)" + _SLASH
    + r"|(?<![\w.~-])" + _SLASH + r"home" + _SLASH + r"[A-Za-z_][\w.-]*" + _SLASH)
DATE = re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b|\b" + "2026" + r"-\d")
TIME_OF_DAY = re.compile(r"\b[0-2]?\d:[0-5]\d(?::[0-5]\d)?\b[^\n]{0,16}?\bUTC\b")
COMMIT_WORD = re.compile(r"\bcommits?\s+`?([0-9a-f]{7,40})\b")
HEX = re.compile(r"(?<![\w-])[0-9a-f]{7,40}(?![\w-])")
SKIP = {"Cargo.lock"}
README_MAX_LINES = 200


def _git(*args: str, stdin: str | None = None) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True,
                          input=stdin, check=True).stdout


def _tracked() -> list[str]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    return [p for p in _git("ls-files", "-z").split("\0") if p]


def _text(path: Path) -> str | None:
    """The file's text, or None for a binary file (a NUL byte, or not UTF-8) or a missing one."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def _product_docs() -> list[Path]:
    docs = sorted((ROOT / "docs").rglob("*.md"))
    return [ROOT / "README.md", *docs]


def _known_commits(words: set[str]) -> set[str]:
    """The words of ``words`` that name a commit of this repository."""
    if not words:
        return set()
    ordered = sorted(words)
    out = _git("cat-file", "--batch-check=%(objecttype)",
               stdin="".join(f"{w}^{{commit}}\n" for w in ordered))
    kinds = out.splitlines()
    return {w for w, k in zip(ordered, kinds) if k == "commit"}


def _where(text: str, pattern: re.Pattern) -> list[str]:
    return [f"{i}: {line.strip()[:120]}" for i, line in enumerate(text.splitlines(), 1)
            if pattern.search(line)]


def test_patterns_catch_what_they_are_for():
    assert MACHINE_PATH.search("CACHE = '" + _SLASH + "work/cache/val'")
    assert MACHINE_PATH.search("see " + _SLASH + "home/alice/pushrs")
    assert MACHINE_PATH.search("cd " + _SLASH + "root/out")
    assert not MACHINE_PATH.search("https://example.org" + _SLASH + "home" + _SLASH + "alice/ "
                                   "and docs" + _SLASH + "work/x and ~" + _SLASH + "work/")
    assert not MACHINE_PATH.search("results/plan" + _SLASH + "work/ and /tmp/pushrs-10k")
    assert DATE.search("measured 2026-12-24") and DATE.search("on 2025-01-31")
    assert not DATE.search("shape polyflap-skewed-30 and 0.30-0.36 m")
    assert TIME_OF_DAY.search("at 11:37-11:44 UTC") and TIME_OF_DAY.search("14:55 UTC")
    assert not TIME_OF_DAY.search("a ratio of 1:2 and UTC later on another line\n")
    assert COMMIT_WORD.search("the code of commit 038fc61").group(1) == "038fc61"
    assert HEX.findall("since 1c83e03 and ab4eceb, not 0xdeadbeef12 or face-a1b2c3d4") == [
        "1c83e03", "ab4eceb"]


def test_no_absolute_machine_path_in_tracked_files():
    bad = []
    for rel in _tracked():
        if rel in SKIP or rel.endswith(".lock"):
            continue
        text = _text(ROOT / rel)
        if text is None:
            continue
        bad += [f"{rel}:{w}" for w in _where(text, MACHINE_PATH)]
    assert not bad, "absolute machine paths (use a --cache option or a per-user default):\n" + \
        "\n".join(bad[:40])


def test_no_dates_or_times_in_readme_and_docs():
    bad = []
    for path in _product_docs():
        text = path.read_text(encoding="utf-8")
        rel = path.relative_to(ROOT)
        bad += [f"{rel}:{w}" for w in _where(text, DATE)]
        bad += [f"{rel}:{w}" for w in _where(text, TIME_OF_DAY)]
    assert not bad, "dates or times of day outside CHANGELOG.md:\n" + "\n".join(bad[:40])


def test_no_commit_hashes_in_readme_and_docs():
    _tracked()  # skips outside a git checkout
    bad, candidates = [], {}
    for path in _product_docs():
        rel = path.relative_to(ROOT)
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if COMMIT_WORD.search(line):
                bad.append(f"{rel}:{i}: {line.strip()[:120]}")
            for word in HEX.findall(line):
                if re.search(r"[a-f]", word) and re.search(r"\d", word):
                    candidates.setdefault(word, []).append(f"{rel}:{i}: {line.strip()[:120]}")
    for word in _known_commits(set(candidates)):
        bad += candidates[word]
    assert not bad, "commit hashes outside CHANGELOG.md:\n" + "\n".join(bad[:40])


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines; at most {README_MAX_LINES}"


def test_readme_quick_start_has_exactly_two_commands():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"^##\s+Quick start\s*$(.*?)(?=^##\s)", text,
                  flags=re.MULTILINE | re.DOTALL | re.IGNORECASE)
    assert m, "README.md has no '## Quick start' section"
    blocks = re.findall(r"^```(?:bash|sh|shell|console)\s*\n(.*?)^```", m.group(1),
                        flags=re.MULTILINE | re.DOTALL)
    assert len(blocks) == 2, f"expected 2 shell commands in the quick start, got {len(blocks)}"
    for block in blocks:
        lines = [ln for ln in block.replace("\\\n", " ").splitlines() if ln.strip()]
        assert len(lines) == 1, f"each quick-start block is one command, got:\n{block}"
    assert "scripts/setup.sh" in blocks[0] and "scripts/test.sh" in blocks[1]


def test_no_dates_in_package_docstrings_and_crate_docs():
    """History belongs in CHANGELOG.md, not in docstrings or Rust docs."""
    bad = []
    for base, pattern in (("python/pushrs", "*.py"), ("python/pushrs", "*.pyi"),
                          ("crates", "*.rs")):
        for path in sorted((ROOT / base).rglob(pattern)):
            text = _text(path)
            if text is None:
                continue
            rel = path.relative_to(ROOT)
            bad += [f"{rel}:{w}" for w in _where(text, DATE)]
    assert not bad, "dates in docstrings or Rust docs:\n" + "\n".join(bad[:40])


#: A reference to a section of a page: ``docs/NAME.md, "Heading"`` (a comment's line breaks and
#: its ``#``, ``///`` or ``//!`` prefixes inside the heading are folded away first).
SECTION_REF = re.compile(r'docs/([a-z0-9_-]+\.md),\s*"([^"]+)"')
_COMMENT_BREAK = re.compile(r"\s*\n\s*(?:///?!?|#:?)?\s*")


def _headings(page: Path) -> set[str] | None:
    if not page.is_file():
        return None
    return {line.lstrip("#").strip().strip("`").lower()
            for line in page.read_text().splitlines() if line.startswith("#")}


def broken_section_refs(text: str, docs: Path) -> list[tuple[str, str]]:
    """The ``(page, heading)`` references in `text` whose page or heading does not exist."""
    out = []
    for m in SECTION_REF.finditer(_COMMENT_BREAK.sub(" ", text)):
        page, heading = m.group(1), m.group(2).strip().lower()
        found = _headings(docs / page)
        if found is None or not any(heading == h or heading in h for h in found):
            out.append((page, m.group(2)))
    return out


def test_section_refs_catch_a_missing_heading(tmp_path):
    (tmp_path / "a.md").write_text("# Title\n\n## The Newton search\n")
    text = 'see docs/a.md, "The Newton search" and docs/a.md, "Gone" and docs/b.md, "X"'
    assert broken_section_refs(text, tmp_path) == [("a.md", "Gone"), ("b.md", "X")]
    assert broken_section_refs('docs/a.md, "The Newton\n    /// search"', tmp_path) == []


THIS = "tests/test_repo_hygiene.py"  # its own examples above name pages that do not exist


def test_every_section_reference_names_a_heading_that_exists():
    bad = []
    for rel in _tracked():
        if not rel.endswith((".py", ".pyi", ".rs", ".md", ".sh")) or rel == THIS:
            continue
        text = _text(ROOT / rel)
        if text is None:
            continue
        bad += [f"{rel}: {page}, {heading!r}" for page, heading in
                broken_section_refs(text, ROOT / "docs")]
    assert bad == [], "references to sections that do not exist:\n" + "\n".join(bad)

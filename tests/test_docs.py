"""The repository documents itself.

* No file cites the developers' own notes, which a user does not have: what the code relies on is in ``docs/``.
* Every citation of a page of ``docs/`` names a page that exists and, if it names a section, a heading of that page
  (README.md and REPRODUCTION.md are checked the same way). A section is cited as ``docs/<page>.md §<heading>``
  (several: ``§<a>, §<b> and §<c>``) or ``docs/<page>.md "<heading>"``; the cited text must start with the whole
  heading. Inside ``docs/`` a bare ``§<heading>`` is a section of the same page.
* ``patches/`` holds only patches the install applies (``patches/README.md``).
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
#: What must not cite outside documents: the package, its tests, experiments, tune configs, patches, CI and the pages.
SCANNED = ["multinav", "tests", "experiments", "tune_configs", "patches", ".ci", "docs",
           "README.md", "REPRODUCTION.md", "pyproject.toml"]
TEXT_SUFFIXES = {".py", ".cpp", ".yaml", ".yml", ".md", ".txt", ".toml", ".csv", ".cfg", ".sh", ""}

# Citations of notes that are not in the repository. The patterns are written so that this file does not match them.
OUTSIDE = [
    (re.compile(r"(?<![\w/])design\.md", re.IGNORECASE), "the developers' design notes: cite docs/design.md"),
    (re.compile(r"\bdecision\s+\d", re.IGNORECASE), "a numbered design decision: cite a section of docs/design.md"),
    (re.compile(r"\bfacts\s*(?:§|:|\.md)|multinav2-fact[s]", re.IGNORECASE),
     "the developers' notes on the reference: cite docs/reference.md"),
    (re.compile(r"rllib[- ]note[s]", re.IGNORECASE), "the developers' notes on RLlib: cite docs/rllib.md"),
    (re.compile(r"\.\./shared|/work/share[d]"), "a directory outside the repository"),
]

#: A page that can be cited by section: one of docs/, README.md or REPRODUCTION.md.
DOC_PATH = re.compile(r"(?<![\w/.-])(docs/[\w.-]+\.md|README\.md|REPRODUCTION\.md)")
# Between a page and its first §, or between two §: spaces, backticks, commas, "and"/"or", a line break with the
# comment marker of the next line (atomic: no backtracking over long runs of spaces).
SEPARATOR = r"(?>(?:[ \t`,;]|\band\b|\bor\b|\n(?:[ \t]*(?:#:?|\*|//))?)*)"
NEXT_SECTION = re.compile(SEPARATOR + "§")
QUOTED = re.compile(r'`?[ \t]*"(\w[^"\n]*)"')


def text_files():
    for name in SCANNED:
        path = ROOT / name
        candidates = [path] if path.is_file() else sorted(path.rglob("*")) if path.is_dir() else []
        for p in candidates:
            if p.is_symlink() or not p.is_file() or "__pycache__" in p.parts or p.suffix not in TEXT_SUFFIXES:
                continue
            try:
                yield p, p.read_text(encoding="utf-8")
            except UnicodeDecodeError:
                continue


def headings(page: Path) -> list[str]:
    """The headings of a markdown page, longest first (code blocks skipped)."""
    found, fenced = [], False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced and (m := re.match(r"#{1,6}\s+(.+?)\s*$", line)):
            found.append(m.group(1))
    return sorted(found, key=len, reverse=True)


def cited_heading(text: str, start: int, heads: list[str]) -> str | None:
    """The heading the text at ``start`` begins with (followed by a non-word character or the end), or None."""
    for head in heads:
        end = start + len(head)
        if text.startswith(head, start) and (end == len(text) or not (text[end].isalnum() or text[end] == "_")):
            return head
    return None


def line_of(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def citation_problems(path: Path, text: str) -> list[str]:
    """Citations of docs/ in ``text`` whose page or section does not exist."""
    rel = path.relative_to(ROOT)
    problems, used = [], set()

    def chain(pos: int, page: str, heads: list[str]) -> None:
        while m := NEXT_SECTION.match(text, pos):
            used.add(m.end() - 1)
            if text.startswith("<", m.end()):  # a template, as in "§<heading>"
                return
            head = cited_heading(text, m.end(), heads)
            if head is None:
                snippet = text[m.end():m.end() + 40].split("\n")[0]
                problems.append(f"{rel}:{line_of(text, m.end())}: {page} has no section §{snippet}…")
                return
            pos = m.end() + len(head)

    for m in DOC_PATH.finditer(text):
        page = ROOT / m.group(1)
        if not page.is_file():
            problems.append(f"{rel}:{line_of(text, m.start())}: {m.group(1)} does not exist")
            continue
        heads = headings(page)
        if (q := QUOTED.match(text, m.end())) and q.group(1) not in heads:
            problems.append(f"{rel}:{line_of(text, m.start())}: {m.group(1)} has no section \"{q.group(1)}\"")
        chain(m.end(), m.group(1), heads)
    if path.parent == DOCS and path.suffix == ".md":  # a bare § inside a page: a section of that page
        heads = headings(path)
        for m in re.finditer("§", text):
            if m.start() not in used and cited_heading(text, m.end(), heads) is None:
                snippet = text[m.end():m.end() + 40].split("\n")[0]
                problems.append(f"{rel}:{line_of(text, m.start())}: no section §{snippet}… on this page")
    return problems


def test_nothing_cites_documents_outside_the_repository():
    problems = []
    for path, text in text_files():
        for pattern, what in OUTSIDE:
            for m in pattern.finditer(text):
                problems.append(f"{path.relative_to(ROOT)}:{line_of(text, m.start())}: {m.group(0)!r} cites {what}")
    assert not problems, "\n".join(problems)


def test_every_citation_of_docs_names_an_existing_section():
    problems = [p for path, text in text_files() for p in citation_problems(path, text)]
    assert not problems, "\n".join(problems)


def test_the_citation_check_catches_a_bad_citation():
    fake = ROOT / "multinav" / "planted.py"
    text = ('"""See docs/reference.md §Network, §Shaping and docs/design.md §5. Terminated and truncated; and\n'
            'docs/reference.md "Network"."""\n')
    assert citation_problems(fake, text) == []
    page = "docs/reference" + ".md"  # split, so that this file does not cite what it plants
    bad = (f'# {page} §Network and §No such section\n# {page} "Nowhere"\n'
           f'# {page.replace("reference", "missing")} §Network\n')
    assert len(citation_problems(fake, bad)) == 3


def readme_section(title: str) -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.MULTILINE | re.DOTALL)
    assert m, f"README.md has no section '## {title}'"
    return m.group(1)


def test_patches_holds_only_patches_the_install_applies():
    readme = ROOT / "patches" / "README.md"
    assert readme.is_file(), "patches/README.md must say which patches there are and why, or that none is needed"
    install, ci = readme_section("Install"), (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    files = sorted(p for p in (ROOT / "patches").rglob("*") if p.is_file() and p != readme)
    problems = []
    for p in files:
        rel = p.relative_to(ROOT).as_posix()
        if p.suffix != ".patch":
            problems.append(f"{rel}: only .patch files (and README.md) belong in patches/")
            continue
        missing = [where for where, text in (("README.md's Install section", install), (".ci/run", ci))
                   if rel not in text]
        if missing:
            problems.append(f"{rel} is not applied by the install: apply it in {' and '.join(missing)} (after pip "
                            "install; CI must also check that it is in place, with a test that fails without it), "
                            "and say in patches/README.md what it fixes and why subclassing could not")
    assert not problems, "\n".join(problems)
    if not files:
        assert "no patch is needed" in readme.read_text(encoding="utf-8"), \
            "patches/ holds no patch: patches/README.md must say that no patch is needed, and why"

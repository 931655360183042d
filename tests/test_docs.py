"""The repository documents itself.

* No file cites the developers' own notes, which a user does not have: what the code relies on is in ``docs/``.
* Every citation of a page of ``docs/`` names a page that exists and, if it names a section, a heading of that page
  (README.md and REPRODUCTION.md are checked the same way). A section is cited as ``docs/<page>.md §<heading>``
  (several: ``§<a>, §<b> and §<c>``) or ``docs/<page>.md "<heading>"``; the cited text must start with the whole
  heading. Inside ``docs/`` a bare ``§<heading>`` is a section of the same page.
* Every path REPRODUCTION.md and ``docs/`` cite exists: backticked paths under the repository's folders, paths in
  their code blocks, image links and links (with a link's ``#anchor`` a heading of its page); and every figure and
  table committed under ``experiments/results/`` is cited by one of them.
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


# What REPRODUCTION.md and docs/ cite must exist: backticked paths under the repository's folders (from its root),
# paths in their code blocks (commands are run from the root), and the targets of image links and links (relative to
# the page, as GitHub resolves them), with a link's #anchor a heading of the page it names.
CITING = ["REPRODUCTION.md", "docs"]
FOLDERS = r"(?:experiments|multinav|docs|tests|tune_configs|patches)/"
BACKTICKED = re.compile(r"`(" + FOLDERS + r"[\w./-]*)([^`]*)`")
IN_CODE = re.compile(r"(?<![\w/.-])(" + FOLDERS + r"[\w./-]*)([^\s]*)")
LINK = re.compile(r"\]\(([^)\s]+)\)")
TEMPLATE = "<{*"  # a path followed by one of these is a pattern: only its folder must exist


def citing_pages() -> list[Path]:
    return [p for name in CITING
            for p in ([ROOT / name] if name.endswith(".md") else sorted((ROOT / name).glob("*.md")))]


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation and symbols dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def split_code(text: str) -> tuple[str, str]:
    """The page's prose and its fenced code blocks, each with the other's lines blanked (line numbers kept)."""
    prose, code, fenced = [], [], False
    for line in text.split("\n"):
        if line.lstrip().startswith("```"):
            fenced = not fenced
            prose.append(""), code.append("")
        else:
            (code if fenced else prose).append(line)
            (prose if fenced else code).append("")
    return "\n".join(prose), "\n".join(code)


def cited_path_problems(page: Path, text: str) -> list[str]:
    """Paths and links in ``text`` (a page at ``page``) that name nothing in the repository."""
    rel = page.relative_to(ROOT)
    problems = []
    prose, code = split_code(text)

    def check(path: str, rest: str, base: Path, pos: int, source: str) -> None:
        target = (base / path.rstrip(".:,;")).resolve()
        if rest and rest[0] in TEMPLATE and not target.exists():
            target = target.parent if not path.endswith("/") else target
        if not target.exists():
            problems.append(f"{rel}:{line_of(source, pos)}: {path} does not exist")

    for pattern, source in ((BACKTICKED, prose), (IN_CODE, code)):
        for m in pattern.finditer(source):
            check(m.group(1), m.group(2), ROOT, m.start(), source)
    for m in LINK.finditer(prose):
        target = m.group(1)
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            problems.append(f"{rel}:{line_of(prose, m.start())}: link target {path} does not exist")
        elif anchor and file.suffix == ".md" and anchor not in {slug(h) for h in headings(file)}:
            problems.append(f"{rel}:{line_of(prose, m.start())}: {path or rel} has no heading with anchor #{anchor}")
    return problems


def test_every_path_the_reproduction_and_docs_cite_exists():
    problems = [p for page in citing_pages() for p in cited_path_problems(page, page.read_text(encoding="utf-8"))]
    assert not problems, "\n".join(problems)


def test_the_path_check_catches_a_missing_path():
    page = ROOT / "docs" / "planted.txt"  # not .md, so that this file does not cite a page that is not there
    good = ("See `experiments/fig2a/`, `multinav/runs.py: group_runs`, `experiments/fig6-whole-potential/candidates/"
            "<file>.yaml` and ![Fig. 2a](../experiments/results/fig2a.png); [Cost](../REPRODUCTION.md#cost).\n"
            "```bash\npython -m multinav train --params experiments/fig2b/rooms8-shaped.yaml --runs 3\n```\n")
    assert cited_path_problems(page, good) == []
    missing = "experiments/fig2a/" + "no-such-curve.yaml"  # split, so that this file does not cite it
    bad = (f"`{missing}` and ![x](../experiments/results/{'no-such'}.png), [y](../REPRODUCTION.md#{'no-such'}),\n"
           "[z](investigations.md#" + "no-such-section)\n"
           "```bash\npython -m multinav train --params " + missing + "\n```\n")
    problems = cited_path_problems(page, bad)
    assert len(problems) == 5, problems
    lines = sorted(p.split(": ")[0].split(":")[1] for p in problems)
    assert lines == ["1", "1", "1", "2", "4"], problems


def test_every_committed_figure_and_table_is_cited():
    """A figure (.png, .pdf) or table (.md, .csv) under experiments/results/ is cited by REPRODUCTION.md or a page of
    docs/, by its path with either of its suffixes."""
    text = "\n".join(page.read_text(encoding="utf-8") for page in citing_pages())
    results = ROOT / "experiments" / "results"
    stems = {p.relative_to(ROOT).with_suffix("").as_posix() for p in results.rglob("*") if p.is_file()}
    uncited = sorted(s for s in stems if not re.search(re.escape(s) + r"\.(png|pdf|md|csv)\b", text))
    assert not uncited, "cite these from REPRODUCTION.md or docs/: " + ", ".join(uncited)

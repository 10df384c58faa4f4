"""
Every section cited as ``spec`` (or with a bare section sign) is a heading of docs/algorithm.md.

Comments, docstrings, presets and documents cite the algorithm document by section number. This
test finds each citation in the tracked *.py, *.md, *.yaml and *.sh files (and the README) and
sorts it by what it names, judged from the text just before the section sign, across a line break
and a comment marker:

- ``spec``, ``docs/algorithm.md`` or nothing at all: the algorithm document. The section must be
  a heading there, and a row reference (the sign, a number, then ``#n``) must name a numbered row
  of a table in that section. Strict.
- the paper (``paper``, ``appendix``, ``App.``, ``Section``, ...), or an appendix-style number
  with a letter (``C.3``): the paper's own numbering, which this repository does not hold. Not
  checked.
- another document named by file name (``ros2-and-mcap.md``): checked against that file's
  headings when the repository has it; a document listed in ``EXTERNAL_DOCUMENTS`` is outside the
  repository and is not checked; any other document name fails, so that each one is a decision.

The section sign is written as an escape in this file, so the test does not cite anything itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import re
import subprocess

import pytest

ROOT = Path(__file__).resolve().parents[1]
ALGORITHM = 'docs/algorithm.md'
SIGN = '\u00a7'

SCANNED_DIRS = ('sspg_ros/', 'scripts/', 'bench/', 'test/', 'launch/', 'config/', 'docs/')
SCANNED_TOP = ('README.md',)
SUFFIXES = ('.py', '.md', '.yaml', '.sh')

# Documents cited by section that live outside this repository (shared project notes). Their
# sections cannot be checked from a clone.
EXTERNAL_DOCUMENTS: frozenset[str] = frozenset()  # none cited now; add one deliberately

# The sections of the specification the code was written against: algorithm.md keeps them all.
SPEC_SECTIONS = (
    '0', '0.1', '0.2', '0.3', '0.4', '1', '2', '2.1', '2.2', '2.3', '2.4', '2.5', '3', '3.1',
    '3.2', '3.3', '4', '4.1', '4.2', '4.3', '4.4', '4.5', '4.6', '5', '5.1', '5.2', '5.3', '5.4',
    '6', '6.1', '6.2', '6.3', '6.4', '6.5', '6.6', '6.7', '6.8', '7', '7.1', '7.2', '7.3', '8',
    '9', '10', '10.1', '11', '12', '13',
)

HEADING = re.compile(r'^(#{1,6})[ \t]+(\d+(?:\.\d+)*)\.?(?=[ \t])')
ANY_HEADING = re.compile(r'^#{1,6}[ \t]')
TABLE_ROW = re.compile(r'^\|[ \t]*(\d+)[ \t]*\|')
CITATION = re.compile(
    SIGN + r'[ \u00a0]?(?P<num>[A-Z](?:\.\d+)*|\d+(?:\.\d+)*)(?P<rows>(?:,?[ \t]*#\d+)*)'
)
ROW = re.compile(r'#(\d+)')
# What may sit between the citing word and the sign: spaces, or a line break followed by
# indentation and a comment or quote marker.
GAP = re.compile(r'[ \t\u00a0]*(?:\n[ \t]*(?:#+|//|\*|>)?[ \t]*)?$')
PAPER_WORDS = re.compile(
    r'(?:\b(?:paper|appendix|appendices|app\.|section|sec\.|eq\.|equation|table|figure|fig\.|'
    r'algorithm|lemma|theorem|thm\.?))$',
    re.IGNORECASE,
)
DOCUMENT = re.compile(r'([\w./-]+\.(?:md|txt|rst|pdf))$')


@dataclass(frozen=True)
class Citation:
    """One section-sign citation: where it is, what it names, which document it points at."""

    path: str
    line: int
    section: str
    rows: tuple[int, ...]
    target: str  # 'spec', 'paper', or the cited document's file name
    text: str  # the citation as written, for messages


def classify(before: str, section: str) -> str:
    """Return what the citation of ``section`` preceded by ``before`` points at."""
    if section[0].isalpha():
        return 'paper'  # appendix numbering such as C.3
    gap = GAP.search(before)
    head = before[: gap.start()] if gap else before
    if PAPER_WORDS.search(head):
        return 'paper'
    doc = DOCUMENT.search(head)
    if doc:
        name = doc.group(1)
        if name.endswith('algorithm.md'):  # docs/algorithm.md, or the spec it was written from
            return 'spec'
        return name
    return 'spec'


def find_citations(path: str, text: str) -> list[Citation]:
    """Every citation in ``text`` (the contents of ``path``)."""
    found = []
    for m in CITATION.finditer(text):
        before = text[max(0, m.start() - 120): m.start()]
        section = m.group('num')
        rows = tuple(int(r) for r in ROW.findall(m.group('rows')))
        line = text.count('\n', 0, m.start()) + 1
        found.append(Citation(path, line, section, rows, classify(before, section),
                              m.group(0).strip()))
    return found


def headings(text: str) -> dict[str, list[int]]:
    """Map each numbered heading of a markdown text to the numbered table rows in its section."""
    sections: dict[str, list[int]] = {}
    current = None
    in_code = False
    for raw in text.splitlines():
        if raw.lstrip().startswith('```'):
            in_code = not in_code
            continue
        if in_code:
            continue
        m = HEADING.match(raw)
        if m:
            current = m.group(2)
            sections.setdefault(current, [])
            continue
        if ANY_HEADING.match(raw):
            current = None
            continue
        row = TABLE_ROW.match(raw)
        if row and current is not None:
            sections[current].append(int(row.group(1)))
    return sections


def scanned_files() -> list[str]:
    """Tracked files the citations are looked for in, plus the algorithm document itself."""
    try:
        out = subprocess.run(
            ['git', 'ls-files'], cwd=ROOT, check=True, capture_output=True, text=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip('not a git checkout: the tracked files are unknown')
    files = {
        f for f in out.splitlines()
        if f.endswith(SUFFIXES) and (f.startswith(SCANNED_DIRS) or f in SCANNED_TOP)
    }
    if (ROOT / ALGORITHM).is_file():
        files.add(ALGORITHM)
    return sorted(f for f in files if (ROOT / f).is_file())


def all_citations() -> list[Citation]:
    """Citations in every scanned file."""
    found = []
    for f in scanned_files():
        text = (ROOT / f).read_text(encoding='utf-8', errors='replace')
        found.extend(find_citations(f, text))
    return found


def unresolved(citations: list[Citation], sections: dict[str, list[int]],
               documents: dict[str, dict[str, list[int]] | None]) -> list[str]:
    """Messages for the citations that name no heading (or row) of their document."""
    problems = []
    for c in citations:
        where = f'{c.path}:{c.line}: {c.text!r}'
        if c.target == 'paper':
            continue
        if c.target == 'spec':
            target, name = sections, ALGORITHM
        else:
            base = c.target.rsplit('/', 1)[-1]
            target = documents.get(base)
            name = c.target
            if target is None and base in EXTERNAL_DOCUMENTS:
                continue
            if target is None:
                problems.append(f'{where} cites {name}, which is neither in the repository nor '
                                f'in EXTERNAL_DOCUMENTS')
                continue
        if c.section not in target:
            problems.append(f'{where}: no section {c.section} in {name}')
            continue
        for r in c.rows:
            if r not in target[c.section]:
                problems.append(f'{where}: section {c.section} of {name} has no row #{r}')
    return problems


def repo_documents() -> dict[str, dict[str, list[int]] | None]:
    """Headings of the tracked markdown files, by file name."""
    docs: dict[str, dict[str, list[int]] | None] = {}
    for f in scanned_files():
        if f.endswith('.md'):
            docs[f.rsplit('/', 1)[-1]] = headings((ROOT / f).read_text(encoding='utf-8'))
    return docs


def algorithm_sections() -> dict[str, list[int]]:
    path = ROOT / ALGORITHM
    assert path.is_file(), f'{ALGORITHM} is missing'
    return headings(path.read_text(encoding='utf-8'))


def test_algorithm_keeps_the_spec_numbering():
    sections = algorithm_sections()
    missing = [s for s in SPEC_SECTIONS if s not in sections]
    assert not missing, f'{ALGORITHM} lacks the headings {missing}'


def test_every_spec_citation_resolves():
    citations = all_citations()
    assert any(c.target == 'spec' for c in citations), 'no citations found: is the scan broken?'
    problems = unresolved(citations, algorithm_sections(), repo_documents())
    assert not problems, (
        f'{len(problems)} citation(s) name no heading of their document:\n' + '\n'.join(problems)
    )


@pytest.mark.parametrize('text, target, section, rows', [
    (f'spec {SIGN}4.1', 'spec', '4.1', ()),
    (f'(see {SIGN}6.4).', 'spec', '6.4', ()),
    (f'spec {SIGN}10 #12, #13', 'spec', '10', (12, 13)),
    (f'# the paper (spec\n    # {SIGN}5.4)', 'spec', '5.4', ()),
    (f'"""(spec\n    {SIGN}6.4."""', 'spec', '6.4', ()),
    (f'docs/algorithm.md {SIGN}5', 'spec', '5', ()),
    (f'paper {SIGN}3.4', 'paper', '3.4', ()),
    (f'appendix {SIGN}B', 'paper', 'B', ()),
    (f'{SIGN}C.3 of the paper', 'paper', 'C.3', ()),
    (f'Table {SIGN}8', 'paper', '8', ()),
    (f'(docs: ros2-and-mcap.md {SIGN}4.1)', 'ros2-and-mcap.md', '4.1', ()),
    (f'docs/baselines.md {SIGN}1.5', 'docs/baselines.md', '1.5', ()),
])
def test_classification(text, target, section, rows):
    (c,) = find_citations('x.py', text)
    assert (c.target, c.section, c.rows) == (target, section, rows)


def test_unresolved_reports_file_line_and_section():
    text = f'ok spec {SIGN}4.1\nbad spec {SIGN}4.9 and {SIGN}10 #99\npaper {SIGN}99\n'
    citations = find_citations('a.py', text)
    sections = headings('## 4. Acting\n### 4.1 Memory\n## 10. Rows\n| 1 | x |\n')
    problems = unresolved(citations, sections, {})
    assert len(problems) == 2
    assert problems[0].startswith('a.py:2:') and 'no section 4.9' in problems[0]
    assert problems[1].startswith('a.py:2:') and 'no row #99' in problems[1]


def test_unknown_document_fails():
    citations = find_citations('a.md', f'see notes.md {SIGN}2\n')
    (problem,) = unresolved(citations, {}, {})
    assert 'notes.md' in problem and 'EXTERNAL_DOCUMENTS' in problem

"""The repository is self-contained: nothing points outside it, and every reference to ``docs/*.md`` resolves
(the file, its relative Markdown links, and the ``§N`` sections that docstrings cite)."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# spelled in pieces so that this file does not match itself
OUTSIDE = (b"shared" + b"/notes", b"../" + b"shared")
DOC_REF = re.compile(r"docs/(?P<name>[\w.-]+\.md)(?P<rest>[^\n]*)")
SECTION = re.compile(r"§(\d+(?:\.\d+)*)")
MD_LINK = re.compile(r"\]\((?P<target>[^)\s#]+)(?:#[^)]*)?\)")


def tracked_files() -> list[Path]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    return [ROOT / p for p in out.decode().split("\0") if p]


def text_files(suffixes=(".py", ".md")) -> list[Path]:
    return [p for p in tracked_files() if p.suffix in suffixes and p.is_file()]


def doc_sections(doc: Path) -> set[str]:
    """Section numbers of a doc's headings (``## 7. Title`` -> "7", ``### 7.4 Title`` -> "7.4")."""
    return {m.group(1) for m in re.finditer(r"^#{2,6} (\d+(?:\.\d+)*)\.? ", doc.read_text(), re.M)}


def test_no_tracked_file_points_outside_the_repository():
    offenders = []
    for path in tracked_files():
        if not path.is_file():  # deleted in the working tree
            continue
        data = path.read_bytes()
        offenders += [f"{path.relative_to(ROOT)}: {s.decode()}" for s in OUTSIDE if s in data]
    assert not offenders, "references to a folder outside the repository:\n" + "\n".join(offenders)


def test_docs_references_resolve():
    missing = []
    for path in text_files():
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            for m in DOC_REF.finditer(line):
                doc = ROOT / "docs" / m["name"]
                where = f"{path.relative_to(ROOT)}:{n}"
                if not doc.is_file():
                    missing.append(f"{where}: docs/{m['name']} does not exist")
                    continue
                # sections cited right after the reference, up to the end of the clause (e.g. "§2 and §10)")
                clause = re.split(r"[):;]", m["rest"], maxsplit=1)[0]
                missing += [f"{where}: docs/{m['name']} has no section {s}"
                            for s in SECTION.findall(clause) if s not in doc_sections(doc)]
    assert not missing, "\n".join(missing)


def test_docs_exist_and_their_relative_links_resolve():
    docs = sorted((ROOT / "docs").glob("*.md"))
    assert {"model.md", "data_and_eval.md", "performance.md", "stack.md"} <= {d.name for d in docs}
    broken = []
    for doc in [*docs, ROOT / "README.md"]:
        for m in MD_LINK.finditer(doc.read_text()):
            target = m["target"]
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                continue
            if not (doc.parent / target).exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target}")
    assert not broken, "\n".join(broken)

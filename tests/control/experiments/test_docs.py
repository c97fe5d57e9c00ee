"""The generated pages (docs/results.md, docs/benchmarks.md, the README's tables) say what the committed
results say, and the generator reads the results rather than carrying numbers of its own."""

import json
import shutil
from pathlib import Path

import pytest

from control.experiments import docs
from data.io import REPO


def test_committed_pages_are_what_the_committed_results_make():
    stale = [p.relative_to(REPO).as_posix() for p in docs.stale_pages(REPO)]
    assert stale == [], f"{stale} differ from what `make docs` makes from results/; run `make docs` and commit"


def _mini_repo(tmp_path: Path) -> Path:
    """A repository with the headline folder's table1.json, claims.json and eye.json, one benchmark output and a
    README with the markers."""
    head = tmp_path / docs.HEADLINE
    head.mkdir(parents=True)
    for name in ("table1.json", "claims.json", "eye.json"):
        shutil.copy(REPO / docs.HEADLINE / name, head / name)
    (tmp_path / "results" / "x_benchmark.txt").write_text("# python benchmarks/x.py   (commit abc)\nrow 1.0\n")
    (tmp_path / "README.md").write_text("intro\n<!-- generated:table1 -->\nSTALE-TABLE\n<!-- /generated:table1 -->\n"
                                        "<!-- generated:eye -->\n<!-- /generated:eye -->\n"
                                        "middle\n<!-- generated:claims -->\n<!-- /generated:claims -->\nend\n")
    (tmp_path / "docs").mkdir()
    return tmp_path


def test_a_changed_result_makes_the_pages_stale_until_they_are_written_again(tmp_path):
    repo = _mini_repo(tmp_path)
    docs.write_pages(repo)
    assert docs.stale_pages(repo) == []
    table = json.loads((repo / docs.HEADLINE / "table1.json").read_text())
    table["rows"]["cam-static"]["real"]["mean"] = 0.123
    (repo / docs.HEADLINE / "table1.json").write_text(json.dumps(table))
    stale = docs.stale_pages(repo)
    assert repo / "README.md" in stale and repo / docs.RESULTS_PAGE in stale
    docs.write_pages(repo)
    assert "12.3" in (repo / "README.md").read_text() and "12.3" in (repo / docs.RESULTS_PAGE).read_text()


def test_a_table_of_another_eye_says_so_on_the_results_page(tmp_path):
    """A table1.json written with eval.camera=random reads on docs/results.md as what it is, not as the policies' own."""
    repo = _mini_repo(tmp_path)
    other = repo / "results" / "cpu" / "swap" / "eval-random-camera"
    other.mkdir(parents=True)
    table = json.loads((repo / docs.HEADLINE / "table1.json").read_text())
    table["settings"]["eval"]["camera"] = "random"
    (other / "table1.json").write_text(json.dumps(table))
    docs.write_pages(repo)
    page = (repo / docs.RESULTS_PAGE).read_text()
    assert page.count("camera replaced by a random one") == 1


def test_readme_blocks_replace_only_what_is_between_their_markers(tmp_path):
    repo = _mini_repo(tmp_path)
    docs.write_pages(repo)
    text = (repo / "README.md").read_text()
    assert text.startswith("intro\n<!-- generated:table1 -->\n") and text.endswith("<!-- /generated:claims -->\nend\n")
    assert "STALE-TABLE" not in text and "\nmiddle\n" in text
    assert "| active + abstr |" in text and "| claim of the paper |" in text
    docs.write_pages(repo)
    assert (repo / "README.md").read_text() == text  # idempotent


def test_a_readme_without_the_markers_is_refused_naming_them(tmp_path):
    repo = _mini_repo(tmp_path)
    (repo / "README.md").write_text("no markers here\n")
    with pytest.raises(docs.DocsError, match="generated:table1"):
        docs.generated_pages(repo)


def test_a_corrupt_results_file_is_named(tmp_path):
    repo = _mini_repo(tmp_path)
    (repo / docs.HEADLINE / "table1.json").write_text("{not json")
    with pytest.raises(docs.DocsError, match="table1.json"):
        docs.generated_pages(repo)


def test_every_benchmark_output_appears_verbatim(tmp_path):
    repo = _mini_repo(tmp_path)
    page = docs.benchmarks_page(repo)
    assert "row 1.0" in page and "`python benchmarks/x.py`" in page

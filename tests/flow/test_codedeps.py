"""The code digest: of the normalised syntax tree (documentation edits rerun nothing), and cached so
that a no-op run stats only the project files and folders a stage depends on."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from tubenerf_flow.flow import codedeps
from tubenerf_flow.flow.codedeps import CodeIndex, SourceCache

TOY = Path(__file__).parent / "toy"


def _states(toy) -> dict[str, dict]:
    r = toy.cli("status", "--json")
    assert r.rc == 0, r.stderr
    return {e["stage"]: e for e in r.events}


def test_comments_docstrings_and_blank_lines_rerun_nothing(toy):
    assert toy.cli("run", "i", "--json").rc == 0
    a, util = toy.root / "stages" / "a.py", toy.root / "helpers" / "util.py"
    src = a.read_text()
    edited = (src.replace('"""Toy stage a."""', '"""Toy stage a, with a longer module docstring."""')
              .replace('"""A number that changes the output."""', '"""A number (its doc edited)."""')
              .replace("# a project helper, imported inside the function", "# a reworded comment")
              .replace("def run(ctx: Context, params: Params) -> None:\n",
                       'def run(ctx: Context, params: Params) -> None:\n    """A new function docstring."""\n\n'))
    edited = "# a new comment on the first line\n\n" + edited
    assert edited.count("docstring") == 2 and "reworded" in edited
    a.write_text(edited)
    util.write_text('"""A helper module docstring."""\n\n\n' + util.read_text() + "# trailing comment\n")
    st = _states(toy)
    assert {s for s, e in st.items() if e["state"] != "fresh"} == set(), st
    assert toy.cli("run", "i", "--json").ran() == set()


def test_a_code_edit_is_stale_and_names_the_file(toy):
    assert toy.cli("run", "i", "--json").rc == 0
    a = toy.root / "stages" / "a.py"
    a.write_text(a.read_text().replace('combine("a" * params.n', 'combine("A" * params.n'))
    st = _states(toy)
    assert st["a"]["state"] == "stale" and st["a"]["reasons"] == ["code stages/a.py"]
    assert st["b"]["reasons"] == ["input a (stale)"]
    util = toy.root / "helpers" / "util.py"
    util.write_text(util.read_text().replace('"+".join', '"-".join'))
    assert _states(toy)["h"]["reasons"] == ["code helpers/util.py", "input f (stale)", "input g (stale)"]


def test_a_warm_index_stats_only_project_paths_and_reads_no_source(tmp_path):
    root = tmp_path / "proj"
    shutil.copytree(TOY, root, ignore=shutil.ignore_patterns("__pycache__"))
    c = root / "stages" / "c.py"
    c.write_text(c.read_text().replace("import os\n", "import os\nimport numpy.linalg\nimport json.decoder\n"))
    cache: dict = {}
    cold = CodeIndex(root, cache)
    want = cold.digest(c)
    assert list(want) == ["helpers/__init__.py", "helpers/special.py", "helpers/util.py", "stages/c.py"]
    assert cold.dirty
    warm = CodeIndex(root, json.loads(json.dumps(cache)))  # as saved in, and read back from, cache/code.json
    assert warm.digest(c) == want and not warm.dirty
    stated = set(warm._stats)
    assert stated == {"", "helpers", *want}, stated  # the root and the package folder, then each file once
    assert not any("numpy" in p or "json" in p for p in stated)


def test_a_new_module_shadowing_an_old_name_is_found_without_a_code_edit(tmp_path):
    """A package ``helpers/special/`` beside the module ``helpers/special.py``: Python imports the
    package. The importing stage did not change, and no file it used went away: only the folder's
    mtime says the resolution did."""
    root = tmp_path / "proj"
    shutil.copytree(TOY, root, ignore=shutil.ignore_patterns("__pycache__"))
    cache: dict = {}
    c = root / "stages" / "c.py"
    assert "helpers/special.py" in CodeIndex(root, cache).digest(c)
    (root / "helpers" / "special").mkdir()
    (root / "helpers" / "special" / "__init__.py").write_text('TAG = "c"\n')
    os.utime(root / "helpers", ns=(1, 1))  # differs from the cached mtime even on a coarse clock
    got = CodeIndex(root, json.loads(json.dumps(cache))).digest(c)
    assert "helpers/special.py" not in got and "helpers/special/__init__.py" in got


def test_presentation_hooks_and_their_imports_are_left_out(tmp_path):
    root = tmp_path / "proj"
    shutil.copytree(TOY, root, ignore=shutil.ignore_patterns("__pycache__"))
    i = root / "stages" / "i.py"
    before = CodeIndex(root, {}).digest(i)
    hook = "\n\ndef view(rec, artifact):\n    from helpers.special import TAG\n    return [TAG]\n"
    i.write_text(i.read_text() + hook)
    assert CodeIndex(root, {}).digest(i) == before


def test_a_syntax_error_in_an_imported_helper_is_one_line_and_exit_2(toy):
    (toy.root / "helpers" / "util.py").write_text("def combine(*parts:\n")
    r = toy.cli("status")
    assert r.rc == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("error: helpers/util.py:1: ") and "fix the syntax" in r.stderr


def test_a_new_store_finds_each_file_by_its_content_in_the_users_cache(tmp_path, monkeypatch):
    """An index with an empty store cache parses nothing the user's cache has seen; an edit is a new
    content, so it is parsed; an entry that is not well formed is parsed again, never trusted."""
    root = tmp_path / "proj"
    shutil.copytree(TOY, root, ignore=shutil.ignore_patterns("__pycache__"))
    c, shared = root / "stages" / "c.py", SourceCache(tmp_path / "user-cache")
    want = CodeIndex(root, {}, shared).digest(c)
    assert want == CodeIndex(root, {}).digest(c)
    parsed: list[str] = []
    real = codedeps._digest_source
    monkeypatch.setattr(codedeps, "_digest_source", lambda src, rel, stage: parsed.append(rel) or real(src, rel, stage))
    assert CodeIndex(root, {}, shared).digest(c) == want and parsed == []
    util = root / "helpers" / "util.py"
    util.write_text(util.read_text().replace('"+".join', '"-".join'))
    edited = CodeIndex(root, {}, shared).digest(c)
    assert parsed == ["helpers/util.py"] and edited["helpers/util.py"] != want["helpers/util.py"]
    assert edited == CodeIndex(root, {}).digest(c)
    entries = sorted(shared.folder.rglob("*.json"))
    assert len(entries) == len(want) + 1
    bad = ['{"sha": "0", "imports": []}', "not json", '{"sha": 1, "imports": []}', "[]", ""]
    for entry, text in zip(entries, bad):
        entry.write_text(text)
    parsed.clear()
    assert CodeIndex(root, {}, shared).digest(c) == edited and sorted(parsed) == sorted(edited)
    parsed.clear()
    assert CodeIndex(root, {}, shared).digest(c) == edited and parsed == []  # written anew


def test_a_users_cache_in_the_way_of_a_file_only_costs_the_parse(tmp_path):
    root = tmp_path / "proj"
    shutil.copytree(TOY, root, ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "a-file").write_text("")
    c = root / "stages" / "c.py"
    shared = SourceCache(tmp_path / "a-file" / "code")
    assert CodeIndex(root, {}, shared).digest(c) == CodeIndex(root, {}).digest(c)
    assert CodeIndex(root, {}, shared).digest(c) == CodeIndex(root, {}).digest(c)


def test_the_users_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("TUBENERF_CACHE_DIR", str(tmp_path / "mine"))
    assert SourceCache.default().folder == tmp_path / "mine" / "code"
    monkeypatch.delenv("TUBENERF_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert SourceCache.default().folder == tmp_path / "xdg" / "tubenerf-flow" / "code"

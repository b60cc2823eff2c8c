"""Pinned digests: a change of key format must be deliberate (bump KEY_FORMAT and these)."""

import pytest

from tubenerf_flow.flow.hashing import canonical, hash_struct, hash_tree


def test_hash_struct_pinned():
    assert hash_struct([]) == "4f53cda18c2baa0c0354bb5f9a3ecbe5ed12ab4d8e11ba873c2f11161202b945"
    assert hash_struct(["key", {"b": 1, "a": [1.5, "x", None, True]}]) == (
        "fc0a935680055ee4302970e671257dbdfa72fc8e1afa317b6e7663440fe06a5b"
    )


def test_canonical_is_order_independent_and_typed():
    assert canonical({"b": 1, "a": 2}) == canonical({"a": 2, "b": 1})
    assert hash_struct(1) != hash_struct(1.0)
    assert hash_struct((1, 2)) == hash_struct([1, 2])
    with pytest.raises(ValueError):
        hash_struct(float("nan"))
    with pytest.raises(TypeError):
        hash_struct({1, 2})


def test_hash_tree_depends_on_names_and_bytes_not_times(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.txt").write_text("hello")
    d1 = hash_tree(tmp_path / "a")
    (tmp_path / "a" / "x.txt").touch()
    assert hash_tree(tmp_path / "a") == d1
    (tmp_path / "a" / "x.txt").write_text("hellp")
    assert hash_tree(tmp_path / "a") != d1


def test_normalised_source_digest_pinned():
    """The code digest hashes the syntax tree written out without line numbers, empty fields or
    string-literal statements: the same on Python 3.11, 3.12 and 3.13 (``ast.dump`` is not)."""
    import ast

    from tubenerf_flow.flow.codedeps import _digest_source, _dump

    src = b'"""Doc."""\nimport os.path  # why\n\n\ndef f(x=1.5):\n    """Doc."""\n    return x\n'
    assert _dump(ast.parse(src)) == (
        "Module(body=[Import(names=[alias(name='os.path')]), FunctionDef(name='f', args=arguments("
        "args=[arg(arg='x')], defaults=[Constant(value=1.5)]), body=[Return(value=Name(id='x', ctx=Load()))])])")
    assert _digest_source(src, "m.py", stage=False) == (
        "077df8a2d85c20ead526604ccae781200838d4b3211e6b3375d6f4e78b34a12b", ["os.path"])


def test_composed_stage_key_pinned_on_the_toy_graph(tmp_path):
    """The key of toy stage ``a`` (profile quick): stage name, code digest, params, versions, inputs.
    A change here changes every stored key: bump KEY_FORMAT, say so in the changelog, update this."""
    import shutil
    from pathlib import Path

    from tubenerf_flow.flow.config import load_config
    from tubenerf_flow.flow.graph import discover
    from tubenerf_flow.flow.runner import Pipeline
    from tubenerf_flow.flow.store import LocalStore

    root = tmp_path / "proj"  # a copy: the key depends on the files' contents, not where they are
    shutil.copytree(Path(__file__).parent / "toy", root, ignore=shutil.ignore_patterns("__pycache__"))
    pipe = Pipeline(root, discover(root), load_config(root / "pipeline.toml"), LocalStore(tmp_path / "store"))
    (a,) = pipe.plan(["a"], "quick", [])
    assert a.parts["code"] == {
        "helpers/__init__.py": "ad2e13b69c4fc1fda46413f740f426fc1793cfc6d6da8d226ba619f1aef48be7",
        "helpers/util.py": "6a24c3995f2d8eb6d06c0bfe381db76bcedaec664c2dfe08a5450eaa00d1ae7b",
        "stages/a.py": "1fe734246449ecdc7a5e6a52019f35e24b18fc7ff41da17e8cb61c902ca70f30",
    }
    assert a.parts["params"] == {"n": 1, "sleep_s": 0.0, "fail": "", "size": 3, "mode": "x"}
    assert a.key == "622412c0ebe1e6cfbe0041f0fc867d71f50890e894a2ac0ec6f552e0a5b381bd"

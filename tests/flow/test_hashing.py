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

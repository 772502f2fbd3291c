"""The safe, position-keeping YAML loader: numbers, duplicates, tags, anchors, syntax errors."""

from pathlib import Path

import pytest

from varstudy.spec import SpecError
from varstudy.spec.yaml_loader import load_document, resolve_plain


@pytest.mark.parametrize(("text", "value"), [
    ("1e-4", 1e-4), ("0.0001", 1e-4), ("1.0e-04", 1e-4), ("1_000_000", 1_000_000), ("-3", -3), (".5", 0.5),
    ("true", True), ("False", False), ("null", None), ("~", None), ("yes", "yes"), ("off", "off"),
    ("0x10", 16), ("linear(1.0,0.1,500000)", "linear(1.0,0.1,500000)"), ("both_pnorm", "both_pnorm"),
])
def test_plain_scalars_follow_yaml_1_2(text: str, value: object) -> None:
    resolved = resolve_plain(text)
    assert resolved == value and type(resolved) is type(value)


def test_positions_of_keys_and_values_are_one_based() -> None:
    doc = load_document("a:\n  b: [1, '2', \"3\"]\n  c: !!str 12\n", "f.yaml")
    assert doc.data == {"a": {"b": [1, "2", "3"], "c": "12"}}
    assert str(doc.loc(("a", "b"))) == "f.yaml:2:3"
    assert str(doc.value_loc(("a", "b"))) == "f.yaml:2:6"
    assert str(doc.loc(("a", "b", 2))) == "f.yaml:2:15"


def test_duplicate_keys_are_an_error_not_silently_overwritten() -> None:
    with pytest.raises(SpecError) as info:
        load_document("studies:\n  main: {}\n  other: {}\n  main: {}\n", "f.yaml")
    assert str(info.value) == ("duplicate key 'main' in 'studies' (first written at line 2); YAML would "
                               "silently keep only the last one (f.yaml:4:3)")
    assert info.value.key_path == "studies.main"


def test_python_object_tags_are_rejected_and_nothing_is_built(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    text = f"methods: !!python/object/apply:os.system ['touch {marker}']\n"
    with pytest.raises(
        SpecError, match=r"tag '!!python/object/apply:os.system' is not allowed.*\(f.yaml:1:10\)"
    ):
        load_document(text, "f.yaml")
    assert not marker.exists()
    with pytest.raises(SpecError, match="tag '!custom' is not allowed"):
        load_document("a: !custom 3\n", "f.yaml")


def test_explicit_core_tags_are_checked() -> None:
    assert load_document("a: !!float 3\n", "f").data == {"a": 3.0}
    with pytest.raises(SpecError, match=r"value 'x' does not match its tag !!int \(f:1:4\)"):
        load_document("a: !!int x\n", "f")


def test_anchors_and_aliases_are_refused_with_a_hint() -> None:
    with pytest.raises(
        SpecError, match=r"anchor '&common' is not allowed.*with `extends:` instead \(f:1:4\)"
    ):
        load_document("a: &common {lr: 1}\nb: *common\n", "f")
    laughs = "a: &a [x, x]\nb: &b [*a, *a]\nc: [*b, *b]\n"
    with pytest.raises(SpecError, match="not allowed"):
        load_document(laughs, "f")


def test_syntax_errors_name_the_line_and_column() -> None:
    with pytest.raises(SpecError) as info:
        load_document("studies:\n  main:\n    methods: [baseline, combined\n", "f.yaml")
    assert "expected ',' or ']'" in str(info.value)
    assert (info.value.line, info.value.column) == (4, 1)
    with pytest.raises(
        SpecError,
        match=r"YAML syntax error: .*found character '\\t' that cannot start any token \(f.yaml:2:1\)",
    ):
        load_document("a: 1\n\tb: 2\n", "f.yaml")


def test_empty_and_multi_document_files() -> None:
    with pytest.raises(SpecError, match="the file is empty"):
        load_document("# nothing\n", "f")
    with pytest.raises(
        SpecError,
        match="YAML syntax error: expected a single document in the stream, but found another document",
    ):
        load_document("a: 1\n---\nb: 2\n", "f")

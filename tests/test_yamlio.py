"""The one YAML reader: duplicate keys refused at any depth, every problem one line naming the file and line."""

from __future__ import annotations

import pytest

from apsojax.yamlio import load_yaml, parse_yaml


class MyError(ValueError):
    pass


def _load(tmp_path, content, name="f.yaml"):
    p = tmp_path / name
    (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
    return p, lambda: load_yaml(p, MyError, "test file")


def _message(tmp_path, content) -> str:
    p, load = _load(tmp_path, content)
    with pytest.raises(MyError) as e:
        load()
    msg = str(e.value)
    assert msg.startswith(f"{p}: ") and "\n" not in msg
    return msg


def test_reads_what_safe_load_reads(tmp_path):
    _, load = _load(tmp_path, "a: 1\nb: {c: [1, 2.5, x]}\nd: 1e-3\ne: .inf\n")
    assert load() == {"a": 1, "b": {"c": [1, 2.5, "x"]}, "d": "1e-3", "e": float("inf")}


@pytest.mark.parametrize(
    "text, key, lines",
    [
        ("a: 1\nb: 2\na: 3\n", "'a'", (3, 1)),  # top level
        ("cam0:\n  K: 1\ncam1:\n  K: 2\ncam0:\n  K: 3\n", "'cam0'", (5, 1)),  # calibration.yaml's defect
        ("top:\n  mid:\n    x: 1\n    y: 2\n    x: 3\n", "'x'", (5, 3)),  # depth 3
        ("list:\n  - {a: 1}\n  - a: 1\n    b: 2\n    a: 2\n", "'a'", (5, 3)),  # in a list item
        ("yes: 1\ntrue: 2\n", "True", (2, 1)),  # equal once loaded
        ("1: a\n1.0: b\n", "1.0", (2, 1)),
    ],
)
def test_duplicate_keys_name_file_key_and_both_lines(tmp_path, text, key, lines):
    msg = _message(tmp_path, text)
    assert f"duplicate key {key} at line {lines[0]} (first at line {lines[1]})" in msg


def test_duplicates_on_one_line_give_columns(tmp_path):
    msg = _message(tmp_path, "{a: 1, b: 2, a: 3}\n")
    assert "duplicate key 'a' at line 1, column 14 (first at line 1, column 2)" in msg


def test_merge_keys_may_be_overridden(tmp_path):
    _, load = _load(tmp_path, "base: &b {x: 1, y: 2}\nd:\n  <<: *b\n  x: 3\ne: {<<: [*b], y: 4}\n")
    assert load() == {"base": {"x": 1, "y": 2}, "d": {"x": 3, "y": 2}, "e": {"x": 1, "y": 4}}
    assert "duplicate key 'x'" in _message(tmp_path, "b: &b {x: 1, x: 2}\nd: {<<: *b}\n")


@pytest.mark.parametrize(
    "text, where",
    [
        ("a: [1, 2\nb: 3\n", "(line 2, column 2)"),
        ("a: 1\n  b: 2\n", "(line 2, column 4)"),
        ("a: b: c\n", "(line 1, column 5)"),
        ("a: 1\n---\nb: 2\n", "(line 2, column 1)"),
        ("a: 'x\x00'\n", "(line 1, column 6)"),
        ("a: !!python/object:os.system x\n", "(line 1, column 4)"),
    ],
)
def test_syntax_errors_give_line_and_column(tmp_path, text, where):
    msg = _message(tmp_path, text)
    assert f"not valid YAML {where}: " in msg


def test_deep_nesting_is_an_error_not_a_crash(tmp_path):
    assert "nested too deeply" in _message(tmp_path, "[" * 20000)


def test_missing_file_directory_and_encodings(tmp_path):
    with pytest.raises(MyError, match=r"nope\.yaml: test file not found$"):
        load_yaml(tmp_path / "nope.yaml", MyError, "test file")
    with pytest.raises(MyError, match="not a file"):
        load_yaml(tmp_path, MyError)
    assert "could not read as UTF-8 text: byte 0xff at line 2, column 4" in _message(tmp_path, b"a: 1\nb: \xff\n")
    assert "UTF-16" in _message(tmp_path, "a: 1\n".encode("utf-16"))
    _, load = _load(tmp_path, "\ufeffa: 1\n".encode())  # a UTF-8 byte-order mark is dropped
    assert load() == {"a": 1}


def test_empty_file_is_none(tmp_path):
    for text in ("", "# only a comment\n", "\ufeff"):
        _, load = _load(tmp_path, text.encode())
        assert load() is None


def test_default_error_class_and_parse_yaml():
    with pytest.raises(ValueError, match=r"^here: duplicate key 'k' at line 2 \(first at line 1\)"):
        parse_yaml("k: 1\nk: 2\n", "here")
    assert parse_yaml("k: [1]\n", "here") == {"k": [1]}


# ---- every reader of the package goes through it: duplicate keys refused, the caller's error class -------


def test_calibration_with_a_camera_twice(example_path, tmp_path):
    from apsojax.cameras import CalibrationError, load_calibration

    text = (example_path / "calibration.yaml").read_text()
    first = text.split("cam1:")[0]  # cam0's entry
    path = tmp_path / "calibration.yaml"
    path.write_text(text + first.replace("t: [283.", "t: [2283."))
    n = text.count("\n")
    with pytest.raises(CalibrationError) as e:
        load_calibration(path)
    assert str(e.value).startswith(f"{path}: duplicate key 'cam0' at line {n + 1} (first at line 1)")


def test_sequence_yaml_with_cameras_twice(example_path, tmp_path):
    import shutil

    from apsojax.sequence import SequenceError, load_sequence

    root = tmp_path / "seq"
    root.mkdir()
    shutil.copy(example_path / "calibration.yaml", root)
    (root / "sequence.yaml").write_text((example_path / "sequence.yaml").read_text() + "cameras: [cam0, cam1]\n")
    with pytest.raises(SequenceError, match=r"sequence\.yaml: duplicate key 'cameras' at line 8 \(first at line 4\)"):
        load_sequence(root)


def test_body_and_thresholds_files_with_a_key_twice(tmp_path):
    from apsojax.adaptive import ThresholdError, Thresholds
    from apsojax.body import BodyDims, BodyError

    body = tmp_path / "body.yaml"
    body.write_text("lengths: {torso: 500}\nradii:\n  torso: [100, 90]\n  torso: [120, 90]\n")
    with pytest.raises(BodyError, match=r"body\.yaml: duplicate key 'torso' at line 4 \(first at line 3\)"):
        BodyDims.from_yaml(body)
    th = tmp_path / "th.yaml"
    th.write_text("tau0: [0.1]\ntau1: [0.2]\ntau0: [0.15]\n")
    with pytest.raises(ThresholdError, match=r"th\.yaml: duplicate key 'tau0' at line 3 \(first at line 1\)"):
        Thresholds.from_yaml(th)
    with pytest.raises(ThresholdError, match=r"nothere\.yaml: thresholds file not found"):
        Thresholds.from_yaml(tmp_path / "nothere.yaml")


@pytest.mark.parametrize(
    "name, content, problem",
    [
        ("pose.yaml", "rx: .nan\n", "DOF 'rx' must be a finite number, got nan"),
        ("pose.yaml", "ry: -.inf\n", "DOF 'ry' must be a finite number, got -inf"),
        ("pose.yaml", "rz: 1.0e+39\n", "DOF 'rz' must be a finite number"),  # beyond float32
        ("pose.json", '{"rx": NaN}', "DOF 'rx' must be a finite number, got nan"),
        ("pose.json", '{"rx": 1, "rx": 2}', "duplicate key 'rx' at line 1, column 11"),
        ("pose.yaml", "rx: yes\n", "DOF 'rx' must be a number, got True"),
        ("pose.yaml", "rx: [1]\n", "DOF 'rx' must be a number"),
        ("pose.yaml", "rx: 1\n  ry: 2\n", "not valid YAML (line 2"),
        ("pose.yaml", "nope: 1\n", "unknown DOF 'nope'"),
    ],
)
def test_initial_pose_files(tmp_path, name, content, problem):
    from apsojax.cli import CLIError, _read_pose

    p = tmp_path / name
    p.write_text(content)
    with pytest.raises(CLIError) as e:
        _read_pose(str(p))
    assert str(e.value).startswith(f"{p}: ") and problem in str(e.value) and "\n" not in str(e.value)


def test_initial_pose_npy_names_the_non_finite_dof(tmp_path):
    import numpy as np

    from apsojax.cli import CLIError, _read_pose

    pose = np.zeros(31)
    pose[4] = np.nan
    np.save(tmp_path / "p.npy", pose)
    with pytest.raises(CLIError, match=r"p\.npy: DOF '\w+' must be a finite number, got nan"):
        _read_pose(str(tmp_path / "p.npy"))
    np.save(tmp_path / "s.npy", np.array(["a"] * 31))
    with pytest.raises(CLIError, match=r"s\.npy: an initial pose is 31 numbers, got shape \(31,\) of <U1"):
        _read_pose(str(tmp_path / "s.npy"))
    ok = tmp_path / "ok.yaml"
    ok.write_text("rx: 1e-3\nry: 2\n")
    assert _read_pose(str(ok))[:2].tolist() == pytest.approx([1e-3, 2.0])

"""Configuration: the example loads, ${VAR} expands, and every error names key, value and why."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from service.config import load_settings, parse_settings
from service.errors import InvalidConfig
from service.vision.targets import CharucoSpec, TagSpec

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"


def example() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def parse(d: dict, env: dict[str, str] | None = None):
    return parse_settings(yaml.safe_dump(d), env or {})


def test_example_describes_a_realistic_rig() -> None:
    s = load_settings(EXAMPLE, {})
    (rig,) = s.rigs
    roles = sorted(c.role for c in rig.cameras)
    assert roles == ["fixed", "fixed", "wrist"]
    assert [c.parent_frame for c in rig.cameras] == ["ee", "base", "base"]
    assert rig.fixed_tags is not None and len(rig.fixed_tags.ids) == 4
    assert all(isinstance(t, TagSpec) for t in rig.fixed_tags.specs())
    assert rig.board is not None
    spec = rig.board.spec()
    assert isinstance(spec, CharucoSpec) and spec.square_length_m == pytest.approx(0.0345)
    assert len(rig.recalibration.poses) == 12
    for c in rig.cameras:
        assert c.nominal is not None and c.nominal.T_parent_camera is not None
        T = c.nominal.T_parent_camera.T()
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6)
        m = c.nominal_model()
        assert (m.width, m.height) == (c.width, c.height)
    assert len(s.auth.tokens) == 3


def test_variables_expand_from_the_environment() -> None:
    d = example()
    d["alerts"] = [{"kind": "slack", "url": "${SLACK_URL}"}]
    s = parse(d, {"SLACK_URL": "https://hooks.slack.com/x"})
    assert s.alerts[0].url == "https://hooks.slack.com/x"
    s = load_settings(EXAMPLE, {"CALWATCH_DB": "sqlite:////tmp/other.db"})
    assert s.database_url == "sqlite:////tmp/other.db"


def test_an_unset_variable_names_its_key() -> None:
    d = example()
    d["alerts"] = [{"kind": "slack", "url": "${NOT_SET_ANYWHERE}"}]
    with pytest.raises(InvalidConfig) as e:
        parse(d)
    assert e.value.key == "alerts[0].url"
    assert "NOT_SET_ANYWHERE" in e.value.why


def test_database_url_env_overrides_the_file() -> None:
    s = parse(example(), {"CALWATCH_DATABASE_URL": "postgresql://u@h/db"})
    assert s.database_url == "postgresql+psycopg://u@h/db"


def test_square_length_in_millimetres_is_refused() -> None:
    d = example()
    d["rigs"][0]["board"]["square_length"] = 34.5
    with pytest.raises(InvalidConfig) as e:
        parse(d)
    assert e.value.key == "rigs[arm-1].board.square_length"
    assert e.value.value == 34.5
    assert "looks like millimetres" in e.value.why
    assert "looks like millimetres" in str(e.value)


@pytest.mark.parametrize(
    ("path", "value", "key", "why"),
    [
        (("rigs", 0, "cameras", 0, "width"), -5, "rigs[arm-1].cameras[wrist].width", "greater"),
        (
            ("rigs", 0, "cameras", 0, "model"),
            "kannala",
            "rigs[arm-1].cameras[wrist].model",
            "pinhole",
        ),
        (("rigs", 0, "id"), "Arm 1", "rigs[Arm 1].id", "pattern"),
        (("rigs", 0, "board", "dictionary"), "DICT_9X9", "rigs[arm-1].board.dictionary", "unknown"),
        (("rigs", 0, "fixed_tags", "size"), 60, "rigs[arm-1].fixed_tags.size", "millimetres"),
        (("rigs", 0, "board", "colour"), "red", "rigs[arm-1].board.colour", "unknown key"),
        (("auth", "tokens", 0, "sha256"), "abc", "auth.tokens[0].sha256", "64 hex"),
        (("database_url",), "mysql://x", "database_url", "sqlite"),
    ],
)
def test_errors_name_key_value_and_why(path, value, key, why) -> None:
    d = example()
    node = d
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    with pytest.raises(InvalidConfig) as e:
        parse(d)
    assert e.value.key == key
    assert why in e.value.why
    assert e.value.details["key"] == key


def test_rig_level_consistency() -> None:
    d = example()
    d["rigs"][0]["cameras"][1]["id"] = "wrist"
    with pytest.raises(InvalidConfig, match="unique"):
        parse(d)
    d = example()
    d["rigs"][0]["ee_tag"]["id"] = 2
    with pytest.raises(InvalidConfig, match="ee_tag"):
        parse(d)


def test_bad_pose_in_config_is_refused() -> None:
    d = example()
    d["rigs"][0]["ee_tag"]["T_ee_tag"] = {
        "matrix": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    }
    with pytest.raises(InvalidConfig) as e:
        parse(d)
    assert e.value.key == "rigs[arm-1].ee_tag.T_ee_tag"
    assert "orthonormal" in e.value.why


def test_legacy_pattern_reaches_the_board() -> None:
    d = example()
    d["rigs"][0]["board"]["legacy_pattern"] = True
    s = parse(d)
    assert s.rigs[0].board is not None and s.rigs[0].board.spec().legacy_pattern


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(InvalidConfig, match="cannot read"):
        load_settings(tmp_path / "missing.yaml", {})
    bad = tmp_path / "bad.yaml"
    bad.write_text("rigs: [\n  - id: a\n   x")
    with pytest.raises(InvalidConfig, match="not valid YAML"):
        load_settings(bad, {})

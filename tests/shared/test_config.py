from __future__ import annotations

from dataclasses import dataclass, field

import pytest
import yaml

from shared import config as cfg
from shared.params import param


@dataclass(frozen=True)
class Inner:
    radius_m: float = param(0.5, "a radius")


@dataclass(frozen=True)
class Alpha:
    gain: float = param(1.0, "a gain")
    count: int = param(3, "a count")
    name: str = param("a", "a name")
    on: bool = param(True, "a switch")
    inner: Inner = field(default_factory=Inner)


SECTIONS = {"alpha": Alpha}


@pytest.fixture
def files(tmp_path):
    conf = tmp_path / "conf.yaml"
    conf.write_text(yaml.safe_dump({"alpha": {"gain": 2.0, "count": 4, "inner": {"radius_m": 0.7}}}))
    var = tmp_path / "variants.yaml"
    var.write_text(yaml.safe_dump({"fast": {"alpha": {"gain": 3.0}}, "empty": None}))
    return conf, var


def load(files, variant=None, sets=()):
    conf, var = files
    return cfg.load(conf, variant, sets, sections=SECTIONS, variants_file=var)["alpha"]


def test_precedence_defaults_file_variant_set(files):
    assert cfg.load(None, sections=SECTIONS)["alpha"] == Alpha()
    a = load(files)
    assert (a.gain, a.count, a.inner.radius_m) == (2.0, 4, 0.7)
    a = load(files, "fast")
    assert (a.gain, a.count) == (3.0, 4)
    a = load(files, "fast", ["alpha.gain=5", "alpha.inner.radius_m=1", "alpha.name=b"])
    assert (a.gain, a.inner.radius_m, a.name, a.count) == (5.0, 1.0, "b", 4)
    assert isinstance(a.gain, float)
    assert load(files, "empty").gain == 2.0


@pytest.mark.parametrize(
    "sets, key",
    [(["alpha.gian=1"], "alpha.gian"), (["alpha.inner.r=1"], "alpha.inner.r"), (["beta.x=1"], "beta")],
)
def test_unknown_keys_name_the_key(files, sets, key):
    with pytest.raises(cfg.ConfigError, match=key.replace(".", r"\.")):
        load(files, sets=sets)


@pytest.mark.parametrize("item", ["alpha.count=2.5", "alpha.on=maybe", "alpha.gain=fast", "alpha.inner=3"])
def test_wrong_types_refused(files, item):
    with pytest.raises(cfg.ConfigError, match="alpha"):
        load(files, sets=[item])


def test_unknown_variant_and_missing_file(files, tmp_path):
    with pytest.raises(cfg.ConfigError, match="unknown variant 'slow'"):
        load(files, "slow")
    with pytest.raises(cfg.ConfigError, match="does not exist"):
        cfg.load(tmp_path / "nope.yaml", sections=SECTIONS)
    with pytest.raises(cfg.ConfigError, match="section.key=value"):
        cfg.parse_set("novalue")


def test_resolved_tree_round_trips(files, tmp_path):
    conf = cfg.load(files[0], "fast", ["alpha.count=9"], sections=SECTIONS, variants_file=files[1])
    again = tmp_path / "resolved.yaml"
    again.write_text(conf.to_yaml())
    assert cfg.load(again, sections=SECTIONS)["alpha"] == conf["alpha"]


def test_shipped_files_are_valid_and_current():
    full = cfg.load()
    shipped = yaml.safe_load(cfg.REFERENCE_FILE.read_text())
    # default.yaml is generated from the dataclasses; it must not drift from them.
    assert shipped == {n: cfg.to_tree(c()) for n, c in cfg.section_classes().items()}
    assert set(full.sections) == set(cfg.SECTIONS)
    for name in cfg.variants():
        cfg.load(variant=name)  # every overlay names only real keys with valid values


def test_the_set_examples_name_real_keys():
    import argparse
    import re

    from shared.service import add_common_args

    parser = argparse.ArgumentParser()
    add_common_args(parser)
    (example,) = re.findall(r"e\.g\.\s+(\S+=\S+)", parser.format_help())
    key, value = example.split("=")
    section, *path = key.split(".")
    got = cfg.load(None, sets=[example])[section]
    for name in path:
        got = getattr(got, name)
    assert got == float(value)


def test_a_changed_default_is_what_a_loaded_config_sees_without_regenerating(monkeypatch, capsys):
    """default.yaml is generated for reference, not a layer: a default edited in its dataclass
    is what every process and command loads, before anyone runs ``python -m shared.docs``."""
    from services.anchors import anchors
    from shared import cli

    @dataclass(frozen=True)
    class Edited(anchors.AnchorParams):
        active_q: float = param(0.45, "an edited default")

    monkeypatch.setattr(anchors, "AnchorParams", Edited)
    assert yaml.safe_load(cfg.REFERENCE_FILE.read_text())["anchors"]["active_q"] == 0.6  # stale
    assert cfg.load()["anchors"].active_q == 0.45
    assert cfg.load(sections=cfg.section_classes(["anchors"]))["anchors"].active_q == 0.45
    assert cfg.load().sources == ["defaults"]
    assert cli.main(["config"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["anchors"]["active_q"] == 0.45
    # Named, it is a file like any other.
    assert cfg.load(cfg.REFERENCE_FILE)["anchors"].active_q == 0.6


def test_readme_parameter_table_is_generated_from_the_dataclasses():
    from shared import docs

    text = docs.README.read_text()
    assert docs.readme_with_table(text) == text, "README table is stale: run python -m shared.docs"
    assert "| `anchors.match_radius_m` | `0.5` |" in text  # tau_m of Table 1, from AnchorParams

"""MeshOptions: defaults, TOML config, CLI flags overriding the config, refusals."""

import pytest

from vascfem.app.cli import build_parser
from vascfem.errors import BadInputError
from vascfem.app.mesh_command import options_from_args
from vascfem.pipeline import MeshOptions


def test_flags_override_config_which_overrides_defaults(tmp_path):
    config = tmp_path / "opts.toml"
    config.write_text('[mesh]\nrel = 0.2\nboundary_layer = 4\nsizing = "distance"\n')
    args = build_parser().parse_args(["mesh", "s.stl", "-o", "o.msh", "--config", str(config), "--rel", "0.5"])
    opts = options_from_args(args)
    assert (opts.rel, opts.boundary_layer, opts.sizing) == (0.5, 4, "distance")
    assert opts.bl_thickness == MeshOptions().bl_thickness


def test_every_option_field_has_a_flag():
    args = vars(build_parser().parse_args(["mesh", "s.stl", "-o", "o.msh"]))
    missing = [f for f in MeshOptions.__dataclass_fields__ if f not in args]
    assert missing == []


@pytest.mark.parametrize("data, words", [
    ({"rell": 0.3}, "unknown option"),
    ({"sizing": "curvature"}, "sizing must be"),
    ({"sizing": "constant"}, "edge-length"),
    ({"order": 3}, "order must be"),
    ({"bl_thickness": -1}, "bl_thickness"),
])
def test_bad_options_are_refused_with_their_name(data, words):
    with pytest.raises(BadInputError, match=words):
        MeshOptions.from_dict(data)


def test_bad_toml_is_a_clear_error(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text("rel = = 3")
    with pytest.raises(BadInputError, match="not valid TOML"):
        MeshOptions.from_toml(config)

"""Command-line flags from the parameter declarations, and the options they give.

Each subcommand that reads a surface takes the flags of the parameters of the stages it runs
(`vascfem.pipeline.groups_until`), plus --config FILE.toml with the same keys; flags given on the
command line override the file, which overrides the declared defaults.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from vascfem.errors import BadInputError
from vascfem.options import ParamGroup
from vascfem.pipeline import GROUPS, OUTPUT, MeshOptions, groups_until

FORMAT_PARAMS = ParamGroup("output", "Output", tuple(p for p in OUTPUT if p.name not in ("allow_invalid", "probes")))
"""The output parameters that choose how a format is written (not whether, nor what else is written)."""


def format_of(param: str) -> str:
    """Return the output suffix a FORMAT_PARAMS parameter applies to (xdmf_layout -> .xdmf, ascii -> .msh)."""
    return ".msh" if param == "ascii" else "." + param.split("_", 1)[0]


def add_param_flags(p: argparse.ArgumentParser, groups) -> None:
    """Add one flag per parameter of `groups` (an argument group each), default None = not given."""
    for group in groups:
        section = p.add_argument_group(group.title)
        for param in group:
            about = [f"default: {param.default_text()}"] + [param.range_text()] * bool(param.range_text() and not param.choices)
            help_text = f"{param.help} ({'; '.join(about + ['repeatable'] * param.multiple)})".replace("%", "%%")
            if param.type is bool:
                section.add_argument(param.flag, dest=param.name, action="store_true", default=None, help=help_text)
            else:
                metavar = param.metavar or (None if param.choices else "N" if param.type is int else "X")
                section.add_argument(param.flag, dest=param.name, type=str if param.path else param.type,
                                     action="append" if param.multiple else "store", nargs=param.nargs,
                                     default=None, choices=param.choices or None,
                                     metavar=tuple(metavar.split()) if param.nargs and metavar else metavar,
                                     help=help_text)


def add_surface_command(p: argparse.ArgumentParser, until: str, groups=None) -> None:
    """Add SURFACE, --config and the flags of `groups` (default: those of the stages up to `until`)."""
    p.add_argument("surface", help="lumen surface (.stl .vtp .ply .obj .off .vtu .vtk)")
    p.add_argument("--config", help="TOML file with the same options (top level or a [mesh] table); flags override it")
    groups = groups or groups_until(until)
    p.set_defaults(until=until, groups=groups)
    add_param_flags(p, groups)


def options_from_args(args) -> MeshOptions:
    """Return MeshOptions: defaults, then the --config file, then the flags given on the command line."""
    groups = getattr(args, "groups", GROUPS)
    given = {p.name: getattr(args, p.name) for g in groups for p in g if getattr(args, p.name, None) is not None}
    if getattr(args, "config", None):
        return MeshOptions.from_toml(args.config, **given)
    return MeshOptions.from_dict(given)


def check_output_suffix(path, suffixes, what: str, folders: tuple[str, ...] = ()) -> Path:
    """Return the output path; BadInputError when its suffix is not one of `suffixes` (nor its name one of
    `folders`, the folder outputs such as mesh-complete) or its folder is missing."""
    path = Path(path)
    if path.suffix.lower() not in suffixes and path.name not in folders:
        raise BadInputError(f"{path}: cannot write {what} as '{path.suffix}'; use one of {', '.join(suffixes)}"
                            + "".join(f" or a folder named {f}" for f in folders))
    if not path.parent.is_dir():
        raise BadInputError(f"{path}: folder {path.parent} does not exist; create it first")
    return path

"""The symmetry layer: dihedral groups, feature layouts, their representations."""

from sgf_cli.symmetry.groups import DihedralGroup, dihedral, parse_group
from sgf_cli.symmetry.layouts import Feature, Layout, Layouts

__all__ = ["DihedralGroup", "Feature", "Layout", "Layouts", "dihedral", "parse_group"]
